"""Start a local `chs serve` as a child process, for tests and notebooks.

It exists so that a researcher (and this package's tests) can get a live server in one
line without knowing its port: `chs serve --port 0` picks a free port and prints
`chs ... listening on http://127.0.0.1:PORT` on stdout, which this module reads. The
server binds to 127.0.0.1 only, keeps sessions in memory (`--ephemeral`), and is stopped
with SIGTERM (then SIGKILL) when the context exits, so no process outlives its user.
"""

from __future__ import annotations

import os
import re
import subprocess
import tempfile
import threading
import time
from typing import List, Optional, Sequence

from .client import Client

_LISTENING = re.compile(r"listening on (http://[0-9.:\[\]a-zA-Z-]+)")


class LocalServer:
    """`with LocalServer("target/debug/chs", model="models/epom-int8.onnx") as srv:` gives
    `srv.url` and `srv.client()`. `start_timeout` bounds the wait for the listening line;
    the server's log (stderr) is kept in `srv.log_path`."""

    def __init__(self, binary: str = "chs", model: Optional[str] = None,
                 args: Sequence[str] = (), start_timeout: float = 60.0,
                 cwd: Optional[str] = None, env: Optional[dict] = None):
        self.binary = binary
        self.cmd: List[str] = [binary, "serve", "--bind", "127.0.0.1", "--port", "0",
                               "--ephemeral"]
        if model is not None:
            self.cmd += ["--model", model]
        self.cmd += list(args)
        self.start_timeout = start_timeout
        self.cwd = cwd
        self.env = env
        self.proc: Optional[subprocess.Popen] = None
        self.url: Optional[str] = None
        self.stdout_lines: List[str] = []
        fd, self.log_path = tempfile.mkstemp(prefix="chs-serve-", suffix=".log")
        os.close(fd)

    def start(self) -> "LocalServer":
        if not os.path.exists(self.binary) and os.sep in self.binary:
            raise FileNotFoundError(f"no chs binary at {self.binary} (build it with "
                                    f"`cargo build`)")
        log = open(self.log_path, "wb")
        env = dict(os.environ if self.env is None else self.env)
        env.setdefault("NO_COLOR", "1")
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=log,
                                     stdin=subprocess.DEVNULL, cwd=self.cwd, env=env,
                                     text=True, bufsize=1)
        log.close()
        found = threading.Event()

        def read() -> None:  # keeps draining stdout so the server never blocks on it
            assert self.proc is not None and self.proc.stdout is not None
            for line in self.proc.stdout:
                self.stdout_lines.append(line.rstrip("\n"))
                m = _LISTENING.search(line)
                if m and not found.is_set():
                    self.url = m.group(1)
                    found.set()
            found.set()

        threading.Thread(target=read, daemon=True).start()
        deadline = time.monotonic() + self.start_timeout
        while not found.wait(0.1):
            if time.monotonic() > deadline:
                self.stop()
                raise TimeoutError(f"`{' '.join(self.cmd)}` printed no listening URL within "
                                   f"{self.start_timeout} s; log:\n{self.log_tail()}")
        if self.url is None:
            code = self.proc.wait(5)
            raise RuntimeError(f"`{' '.join(self.cmd)}` exited ({code}) before listening; "
                               f"log:\n{self.log_tail()}")
        return self

    def client(self, **kw) -> Client:
        assert self.url is not None, "start() the server first"
        return Client(self.url, **kw)

    def log_tail(self, n: int = 40) -> str:
        try:
            with open(self.log_path, errors="replace") as f:
                return "".join(f.readlines()[-n:])
        except OSError:
            return ""

    def stop(self, grace: float = 10.0) -> Optional[int]:
        """SIGTERM, then SIGKILL after `grace` seconds; the exit status."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(grace)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode

    def __enter__(self) -> "LocalServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
