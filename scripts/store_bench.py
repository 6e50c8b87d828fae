"""Durable steps per second of running `chs serve` nodes, closed loop: each of N threads
makes a session and steps it as fast as it is answered for S seconds.

Exists to compare the stores' commit cost (`--data-dir` redb against `--store postgres://`)
on the same binary, and the throughput of 1, 2 and 3 nodes sharing one PostgreSQL
(scripts/cluster_bench.sh):

    python3 scripts/store_bench.py BASE_URL[,BASE_URL...] [THREADS] [SECONDS] [KIND]

With several base URLs, thread i makes and steps its session on URL i mod n. KIND is
`tiny` (the default: one robot on a 1 x 8 floor, so that planning costs nothing and a step
is mostly its commit) or `sim32` (a simulated world, 32 robots on a 32 x 32 floor with 20 %
obstacles, lifelong: a step is mostly planning)."""
import sys, threading, time
import requests

bases = [b.rstrip("/") for b in sys.argv[1].split(",")]
threads = int(sys.argv[2]) if len(sys.argv) > 2 else 8
seconds = float(sys.argv[3]) if len(sys.argv) > 3 else 10.0
kind = sys.argv[4] if len(sys.argv) > 4 else "tiny"
lat, lock = [], threading.Lock()
SESSION = {
    "tiny": {
        "map": {"kind": "rows", "rows": ["........"]},
        "agents": [{"id": "a", "start": {"row": 0, "col": 0}, "goal": {"row": 0, "col": 7}}],
        "config": {"on_target": "nothing"}},
    "sim32": {
        "world": "simulated",
        "map": {"kind": "generate", "generator": "random", "width": 32, "height": 32,
                "density": 0.2, "seed": 7},
        "random_agents": {"count": 32, "seed": 7},
        "config": {"on_target": "restart", "max_steps": 0}},
}[kind]


def run(i, start_at, stop_at):
    base = bases[i % len(bases)]
    s = requests.Session()
    r = s.post(f"{base}/v1/sessions", json=SESSION)
    r.raise_for_status()
    sid, seq, mine = r.json()["session"]["id"], 0, []
    while time.monotonic() < start_at:
        time.sleep(0.01)
    while time.monotonic() < stop_at:
        seq += 1
        t = time.monotonic()
        r = s.post(f"{base}/v1/sessions/{sid}/step", json={"seq": seq})
        r.raise_for_status()
        mine.append(time.monotonic() - t)
    with lock:
        lat.extend(mine)


# Every session is made before the clock starts.
start_at = time.monotonic() + 2.0
stop_at = start_at + seconds
ts = [threading.Thread(target=run, args=(i, start_at, stop_at)) for i in range(threads)]
[t.start() for t in ts]
[t.join() for t in ts]
took = time.monotonic() - start_at
lat.sort()
q = lambda p: lat[min(len(lat) - 1, int(p * len(lat)))] * 1000
print(f"{kind}: {len(bases)} URL(s), {threads} sessions, {took:.1f} s: {len(lat)} steps, "
      f"{len(lat) / took:.0f} steps/s, p50 {q(0.5):.2f} ms, p99 {q(0.99):.2f} ms")
