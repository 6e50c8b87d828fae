"""Durable steps per second of a running `chs serve`, closed loop: each of N threads makes
a small external session (one robot on a 1 x 8 floor, so that planning costs nothing and a
step is mostly its commit) and steps it as fast as it is answered for S seconds.

Exists to compare the stores' commit cost (`--data-dir` redb against `--store postgres://`)
on the same binary: python3 scripts/store_bench.py BASE_URL [THREADS] [SECONDS]."""
import sys, threading, time
import requests

base = sys.argv[1].rstrip("/")
threads = int(sys.argv[2]) if len(sys.argv) > 2 else 8
seconds = float(sys.argv[3]) if len(sys.argv) > 3 else 10.0
lat, lock = [], threading.Lock()


def run(stop_at):
    s = requests.Session()
    r = s.post(f"{base}/v1/sessions", json={
        "map": {"kind": "rows", "rows": ["........"]},
        "agents": [{"id": "a", "start": {"row": 0, "col": 0}, "goal": {"row": 0, "col": 7}}],
        "config": {"on_target": "nothing"}})
    r.raise_for_status()
    sid, seq, mine = r.json()["session"]["id"], 0, []
    while time.monotonic() < stop_at:
        seq += 1
        t = time.monotonic()
        r = s.post(f"{base}/v1/sessions/{sid}/step", json={"seq": seq})
        r.raise_for_status()
        mine.append(time.monotonic() - t)
    with lock:
        lat.extend(mine)


stop_at = time.monotonic() + seconds
ts = [threading.Thread(target=run, args=(stop_at,)) for _ in range(threads)]
t0 = time.monotonic()
[t.start() for t in ts]
[t.join() for t in ts]
took = time.monotonic() - t0
lat.sort()
q = lambda p: lat[min(len(lat) - 1, int(p * len(lat)))] * 1000
print(f"{threads} sessions, {took:.1f} s: {len(lat)} steps, {len(lat) / took:.0f} steps/s, "
      f"p50 {q(0.5):.2f} ms, p99 {q(0.99):.2f} ms")
