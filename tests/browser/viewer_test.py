"""The viewer in a real headless Chromium, driven over the DevTools protocol.

Opens the page of a simulated session on a running server, checks that the page is live,
that the step counter advances, that agents move and that the canvas redraws, saves a
screenshot, then deletes the session and checks that the page says it is gone. Usage: viewer_test.py BASE_URL SESSION_ID SCREENSHOT_PATH
"""
import base64, hashlib, json, os, shutil, subprocess, sys, tempfile, time, urllib.request

import websocket  # websocket-client

base, session, shot = sys.argv[1], sys.argv[2], sys.argv[3]
chrome = shutil.which("chromium") or shutil.which("chromium-browser")
if not chrome:
    sys.exit("viewer test: chromium not found (Debian: apt-get install chromium)")
profile = tempfile.mkdtemp()
proc = subprocess.Popen(
    [chrome, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
     "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic",
     f"--user-data-dir={profile}", "--remote-debugging-port=0", "--remote-allow-origins=*", "--window-size=1366,768",
     "about:blank"],
    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
try:
    # Chromium prints the DevTools address on stderr.
    ws_url = None
    deadline = time.time() + 30
    while time.time() < deadline and not ws_url:
        line = proc.stderr.readline()
        if "DevTools listening on" in line:
            ws_url = line.strip().split(" on ", 1)[1]
    assert ws_url, "chromium did not start its DevTools endpoint"
    port = ws_url.split(":")[2].split("/")[0]
    targets = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json"))
    page = next(t for t in targets if t["type"] == "page")
    ws = websocket.create_connection(page["webSocketDebuggerUrl"], timeout=30)
    ids = iter(range(1, 10**6))

    def call(method, **params):
        i = next(ids)
        ws.send(json.dumps({"id": i, "method": method, "params": params}))
        while True:
            m = json.loads(ws.recv())
            if m.get("id") == i:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})

    def js(expr):
        r = call("Runtime.evaluate", expression=expr, returnByValue=True)
        return r["result"].get("value")

    call("Page.enable")
    call("Page.navigate", url=f"{base}/sessions/{session}")

    def wait_for(what, cond, timeout=20):
        end = time.time() + timeout
        while time.time() < end:
            v = js(cond)
            if v:
                return v
            time.sleep(0.1)
        raise AssertionError(f"timed out waiting for {what}; status "
                             f"{js('document.body.dataset.status')!r}, step {js('document.body.dataset.step')!r}")

    wait_for("the page to go live", "document.body.dataset.status === 'live'")
    wait_for("a first step", "Number(document.body.dataset.step) > 0")
    step1 = int(js("document.body.dataset.step"))
    pos1 = js("document.body.dataset.positions")
    canvas1 = hashlib.sha1(js("document.getElementById('map').toDataURL()").encode()).hexdigest()
    wait_for("the step counter to advance", f"Number(document.body.dataset.step) >= {step1 + 5}")
    step2 = int(js("document.body.dataset.step"))
    pos2 = js("document.body.dataset.positions")
    canvas2 = hashlib.sha1(js("document.getElementById('map').toDataURL()").encode()).hexdigest()
    assert int(js("document.getElementById('step').textContent")) >= step2
    assert js("document.title").startswith("chs · step ")
    assert pos1 and pos2 and pos1 != pos2, "agents did not move"
    assert canvas1 != canvas2, "the canvas did not redraw"
    moved = sum(a != b for a, b in zip(pos1.split(";"), pos2.split(";")))
    png = base64.b64decode(call("Page.captureScreenshot", format="png")["data"])
    os.makedirs(os.path.dirname(shot) or ".", exist_ok=True)
    with open(shot, "wb") as f:
        f.write(png)
    # The session goes away: the page says so instead of spinning.
    req = urllib.request.Request(f"{base}/v1/sessions/{session}", method="DELETE")
    urllib.request.urlopen(req).read()
    wait_for("the page to report the session gone", "document.body.dataset.status === 'closed'")
    banner = js("document.getElementById('banner').textContent")
    assert banner and "deleted" in banner.lower(), f"banner: {banner!r}"
    print(f"viewer test: live, step {step1} -> {step2}, {moved} agents moved, "
          f"canvas redrawn, screenshot {shot} ({len(png)} bytes); "
          f"after the delete: {banner.strip()!r}")
finally:
    proc.kill()
    shutil.rmtree(profile, ignore_errors=True)
