"""The session WebSocket through the client: hello, snapshot, every REST step seen as a
`step_result` equal to the REST answer, typed events, and steps over the socket."""

import pytest

from chs_client import AgentReport, ChsError, Hello, Pos, StepResult
from chs_client.stream import SessionSocket
from helpers import ROWS, two_robots, window

START = {"r1": (0, 0), "r2": (5, 0)}


def reports(positions):
    return [AgentReport(i, Pos.of(p), window=window(p)) for i, p in positions.items()]


def next_of_type(events, kind):
    for m in events:
        t = m["type"] if isinstance(m, dict) else m.type
        if t in ("error", "lagged"):
            raise AssertionError(f"stream: {m}")
        if t == kind:
            return m
    raise AssertionError(f"the stream ended before a {kind}")


def test_stream_sees_every_step(client):
    s = client.create_session(ROWS, two_robots(), config={"obs_radius": 1})
    events = client.stream(s.id, timeout=10)
    hello = next(events)
    assert hello["type"] == "hello" and hello["session"]["id"] == s.id
    snap = next_of_type(events, "snapshot")
    assert snap["state"]["session"]["seq"] == 0
    pos = dict(START)
    for seq in range(1, 4):
        r = client.step(s.id, seq, reports(pos))
        m = next_of_type(events, "step_result")
        assert m["result"] == r.raw, f"seq {seq}: the streamed result is not the REST answer"
        pos = {a.id: (a.next.row, a.next.col) for a in r.actions}
    events.close()


def test_typed_stream_and_session_closed(client):
    s = client.create_session(ROWS, two_robots(), config={"obs_radius": 1})
    events = client.stream(s.id, typed=True, timeout=10)
    hello = next(events)
    assert isinstance(hello, Hello) and hello.session.id == s.id and hello.protocol >= 1
    next_of_type(events, "snapshot")
    r = client.step(s.id, 1, reports(START))
    ev = next_of_type(events, "step_result")
    assert isinstance(ev, StepResult)
    assert ev.result.raw == r.raw and {a.id for a in ev.agents} == {"r1", "r2"}
    client.delete_session(s.id)
    next_of_type(events, "session_closed")
    assert list(events) == []  # the generator ends after session_closed


def test_step_over_the_socket(client):
    s = client.create_session(ROWS, two_robots(), config={"obs_radius": 1})
    with SessionSocket(client, s.id, timeout=10) as sock:
        assert sock.hello["type"] == "hello"
        r = sock.step(1, reports(START))
        assert r.seq == 1 and len(r.actions) == 2
        assert sock.step(1, reports(START)).raw == r.raw  # idempotent over WS too
        with pytest.raises(ChsError) as e:
            sock.step(1, [AgentReport("r1", Pos(3, 0))])
        # the same seq with another body, or a jump: refused either way, with a status
        assert e.value.status in (409, 422)
    assert client.get_session(s.id).session.step == 1
