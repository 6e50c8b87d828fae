"""Fixtures for the chs-client tests: one live `chs serve` for the whole run.

The tests exist to check the client against the real service, not a mock: they start
`target/debug/chs serve --port 0 --ephemeral --model models/epom-int8.onnx` (or $CHS_BIN),
read the URL it prints, and stop it at the end. Every test also has a hard time limit
(SIGALRM, $CHS_TEST_TIMEOUT seconds, 120 by default) so a hung socket fails the test
instead of the CI run.
"""

import os
import signal
from pathlib import Path

import pytest

from chs_client import LocalServer

ROOT = Path(__file__).resolve().parents[3]
BIN = os.environ.get("CHS_BIN", str(ROOT / "target" / "debug" / "chs"))
MODEL = os.environ.get("CHS_MODEL", str(ROOT / "models" / "epom-int8.onnx"))
TEST_TIMEOUT = int(os.environ.get("CHS_TEST_TIMEOUT", "120"))


@pytest.fixture(scope="session")
def server():
    if not Path(BIN).exists():
        pytest.fail(f"no chs binary at {BIN}: build it with `cargo build` (or set CHS_BIN)",
                    pytrace=False)
    srv = LocalServer(BIN, model=MODEL, start_timeout=60, cwd=str(ROOT))
    srv.start()
    yield srv
    code = srv.stop()
    # SIGTERM is a graceful stop: anything but 0 (or death by the signal) is worth a look.
    assert code in (0, -signal.SIGTERM), f"chs serve exited {code}; log:\n{srv.log_tail()}"


@pytest.fixture
def client(server):
    return server.client(timeout=20)


@pytest.fixture(autouse=True)
def hard_timeout(request):
    def expired(signum, frame):
        raise TimeoutError(f"{request.node.nodeid} ran past {TEST_TIMEOUT} s")
    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(TEST_TIMEOUT)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)
