"""The client side of scripts/compose-test.sh: drives one external session through the
published port of the compose deployment, over REST and WebSocket, and checks after each
restart that every acknowledged step is still there.

    compose_client.py create  STATE BASE TOKEN   # an external session, 4 robots
    compose_client.py stream  STATE N            # N REST steps, each seen on a WebSocket
                                                 # subscription, then one step over it
    compose_client.py recovered STATE            # after a restart: the session, its last
                                                 # answer and seq as acknowledged
    compose_client.py auth    STATE              # no token or a wrong one: 401

STATE is a JSON file holding what the server acknowledged (the last request and answer).
Every request has a timeout; the server is only ever reached on 127.0.0.1.
"""

import json
import sys
import time
import urllib.error
import urllib.request

import websocket  # websocket-client

TIMEOUT = 10


def fail(msg):
    print(f"compose-test: FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def load(path):
    with open(path) as f:
        return json.load(f)


def save(path, st):
    with open(path, "w") as f:
        json.dump(st, f)


def http(st, method, path, body=None, token=True):
    """(status, parsed body) of one request; token=False sends none, a str sends that one."""
    headers = {"content-type": "application/json"}
    if token is True:
        headers["authorization"] = f"Bearer {st['token']}"
    elif token:
        headers["authorization"] = f"Bearer {token}"
    data = json.dumps(body).encode() if body is not None else None
    req = urllib.request.Request(st["base"] + path, data=data, headers=headers, method=method)
    try:
        with urllib.request.urlopen(req, timeout=TIMEOUT) as r:
            return r.status, json.loads(r.read() or b"null")
    except urllib.error.HTTPError as e:
        raw = e.read()
        try:
            return e.code, json.loads(raw)
        except ValueError:
            return e.code, raw.decode(errors="replace")


# A 12 x 48 hall with shelves: robots that cross it corner to corner need more steps than
# the whole test takes (58 at least), so every phase moves them.
ROWS = ["." * 48] * 2 + [("...." + "#" * 8) * 4] + ["." * 48] * 2 + [("......#####." * 4)] \
    + ["." * 48] * 2 + [("...." + "#" * 8) * 4] + ["." * 48] * 3
AGENTS = [("r1", (0, 0), (11, 47)), ("r2", (11, 0), (0, 47)),
          ("r3", (0, 47), (11, 0)), ("r4", (11, 47), (0, 0))]
SESSION = {
    "name": "compose test",
    "map": {"kind": "rows", "rows": ROWS},
    "agents": [{"id": i, "start": {"row": s[0], "col": s[1]}, "goal": {"row": g[0], "col": g[1]}}
               for i, s, g in AGENTS],
    "config": {"obs_radius": 1, "knowledge": "shared", "on_target": "finish"},
}


def window(p, r=1):
    """What a robot at p senses: the hall's cells around it, walls past the edge."""
    def cell(row, col):
        inside = 0 <= row < len(ROWS) and 0 <= col < len(ROWS[0])
        return ROWS[row][col] if inside else "#"
    return ["".join(cell(p["row"] + dr, p["col"] + dc) for dc in range(-r, r + 1))
            for dr in range(-r, r + 1)]


def step_body(st, seq):
    return {"seq": seq, "agents": [{"id": i, "position": p, "window": window(p)}
                                   for i, p in st["positions"].items()]}


def acknowledge(st, req, resp):
    assert resp["seq"] == req["seq"], (req["seq"], resp)
    st["seq"] = resp["seq"]
    st["step"] = resp["step"]
    st["last_request"] = req
    st["last_response"] = resp
    # The robots do as they are told: next step they report the cell they were sent to.
    st["reported"] = {a["id"]: a["position"] for a in req["agents"]}
    st["positions"].update({a["id"]: a["next"] for a in resp["actions"]})
    st["acked"] += 1


def create(path, base, token):
    body = SESSION
    st = {"base": base.rstrip("/"), "token": token, "seq": 0, "step": 0, "acked": 0}
    status, r = http(st, "POST", "/v1/sessions", body)
    if status != 201:
        fail(f"create: {status} {r}")
    st["id"] = r["session"]["id"]
    st["positions"] = {a["id"]: a["position"] for a in r["agents"]}
    save(path, st)
    print(f"compose-test: created external session {st['id']}")


def ws_connect(st):
    url = st["base"].replace("http://", "ws://", 1) + f"/v1/sessions/{st['id']}/ws"
    ws = websocket.create_connection(
        url, timeout=TIMEOUT, header=[f"Authorization: Bearer {st['token']}"])
    hello = json.loads(ws.recv())
    if hello.get("type") != "hello":
        fail(f"websocket: expected hello first, got {hello}")
    return ws, hello


def ws_until(ws, kind, pred=lambda m: True):
    """The next message of type `kind` satisfying pred; other events are skipped."""
    deadline = time.monotonic() + TIMEOUT
    while time.monotonic() < deadline:
        m = json.loads(ws.recv())
        if m.get("type") == "lagged":
            fail(f"websocket: lagged {m}")
        if m.get("type") == "error":
            fail(f"websocket: error {m}")
        if m.get("type") == kind and pred(m):
            return m
    fail(f"websocket: no {kind} within {TIMEOUT} s")


def result_seq(m):
    return m["result"]["seq"]


def stream(path, n):
    st = load(path)
    ws, hello = ws_connect(st)
    if hello["session"]["seq"] != st["seq"]:
        fail(f"websocket: hello at seq {hello['session']['seq']}, acknowledged {st['seq']}")
    ws.send(json.dumps({"type": "subscribe"}))
    snap = ws_until(ws, "snapshot")
    if snap["state"]["session"]["seq"] != st["seq"]:
        fail(f"websocket: snapshot at seq {snap['state']['session']['seq']}, "
             f"acknowledged {st['seq']}")
    for _ in range(n):
        req = step_body(st, st["seq"] + 1)
        status, r = http(st, "POST", f"/v1/sessions/{st['id']}/step", req)
        if status != 200:
            fail(f"step seq {req['seq']}: {status} {r}")
        acknowledge(st, req, r)
        save(path, st)
        event = ws_until(ws, "step_result", lambda m: result_seq(m) == req["seq"])
        if event["result"] != r:
            fail(f"websocket: the step_result of seq {req['seq']} is not the REST answer")
    # One step over the socket itself.
    req = step_body(st, st["seq"] + 1)
    ws.send(json.dumps(dict(req, type="step")))
    m = ws_until(ws, "step_result", lambda m: result_seq(m) == req["seq"])
    acknowledge(st, req, m["result"])
    save(path, st)
    ws.close()
    print(f"compose-test: {n} steps over REST, each streamed on a WebSocket, and 1 over it; "
          f"seq {st['seq']}, {st['acked']} acknowledged in all")


def recovered(path):
    st = load(path)
    status, r = http(st, "GET", f"/v1/sessions/{st['id']}")
    if status != 200:
        fail(f"the session is gone after the restart: GET {status} {r}")
    s = r["session"]
    if (s["seq"], s["step"]) != (st["seq"], st["step"]):
        fail(f"the session came back at seq {s['seq']} step {s['step']}; "
             f"acknowledged seq {st['seq']} step {st['step']}")
    got = {a["id"]: a["position"] for a in r["agents"]}
    if got != st["reported"]:
        fail(f"agents at {got}, last reported {st['reported']}")
    # The last acknowledged step, sent again, gives the same answer without stepping.
    status, again = http(st, "POST", f"/v1/sessions/{st['id']}/step", st["last_request"])
    if status != 200 or again != st["last_response"]:
        fail(f"re-sending seq {st['seq']}: {status}, answer differs:\n{again}\nvs\n"
             f"{st['last_response']}")
    # And an older seq is refused: the server's last seq is exactly ours.
    old = dict(st["last_request"], seq=st["seq"] - 1)
    status, r = http(st, "POST", f"/v1/sessions/{st['id']}/step", old)
    if status != 409:
        fail(f"an older seq after the restart: {status} {r}, expected 409")
    print(f"compose-test: session {st['id']} recovered at seq {st['seq']}; "
          f"the last answer is the acknowledged one")


def auth(path):
    st = load(path)
    for token, what in ((False, "no token"), ("wrong-" + st["token"], "a wrong token")):
        for method, p in (("GET", "/v1/sessions"), ("GET", f"/v1/sessions/{st['id']}")):
            status, r = http(st, method, p, token=token)
            if status != 401:
                fail(f"{method} {p} with {what}: {status}, expected 401")
        status, r = http(st, "POST", f"/v1/sessions/{st['id']}/step",
                         step_body(st, st["seq"] + 1), token=token)
        if status != 401:
            fail(f"a step with {what}: {status}, expected 401")
    url = st["base"].replace("http://", "ws://", 1) + f"/v1/sessions/{st['id']}/ws"
    try:
        websocket.create_connection(url, timeout=TIMEOUT).close()
        fail("a WebSocket without a token was accepted")
    except websocket.WebSocketBadStatusException as e:
        if e.status_code != 401:
            fail(f"a WebSocket without a token: {e.status_code}, expected 401")
    status, _ = http(st, "GET", "/healthz", token=False)
    if status != 200:
        fail(f"/healthz without a token: {status}")
    print("compose-test: without the token (or with a wrong one): 401 on REST and WebSocket")
    cross_origin(st)


def raw(st, method, path, headers):
    """(status, response headers) of one request with exactly `headers`."""
    req = urllib.request.Request(st["base"] + path, headers=headers, method=method)
    try:
        with urllib.request.urlopen(req, timeout=TIMEOUT) as r:
            return r.status, r.headers
    except urllib.error.HTTPError as e:
        return e.code, e.headers


def cross_origin(st):
    """The compose defaults against a page of another site: its requests without the
    token are refused and its browser is not allowed to read any answer; a token in a REST
    URL is refused too (only the WebSocket handshake may carry one)."""
    evil = {"Origin": "http://evil.example"}
    status, h = raw(st, "GET", "/v1/sessions", evil)
    if status != 401 or h.get("access-control-allow-origin"):
        fail(f"a cross-origin request without the token: {status}, "
             f"allow-origin {h.get('access-control-allow-origin')!r}; expected 401 and none")
    status, h = raw(st, "OPTIONS", "/v1/sessions",
                    dict(evil, **{"Access-Control-Request-Method": "POST"}))
    if h.get("access-control-allow-origin"):
        fail(f"a cross-origin preflight was allowed: {status} {dict(h)}")
    status, _ = raw(st, "GET", f"/v1/sessions?token={st['token']}", {})
    if status != 401:
        fail(f"a token in a REST URL: {status}, expected 401")
    print("compose-test: a cross-origin page gets 401 and no CORS grant; a token in a REST URL gets 401")


if __name__ == "__main__":
    cmd, args = sys.argv[1], sys.argv[2:]
    if cmd == "create":
        create(*args)
    elif cmd == "stream":
        stream(args[0], int(args[1]))
    elif cmd == "recovered":
        recovered(*args)
    elif cmd == "auth":
        auth(*args)
    else:
        fail(f"unknown command {cmd}")
