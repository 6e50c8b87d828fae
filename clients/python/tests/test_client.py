"""REST against the live server: create, step, idempotent retries, typed errors, fleet
changes. These exist so that the Python client breaks visibly when the wire protocol
(openapi/openapi.json) and the client drift apart."""

import urllib.parse

import pytest

from chs_client import AgentReport, AgentSpec, ChsConnectionError, ChsError, Client, Pos
from helpers import ROWS, LosingProxy, two_robots, window


def new_session(client, **config):
    cfg = {"obs_radius": 1}
    cfg.update(config)
    return client.create_session(ROWS, two_robots(), config=cfg, name="pytest")


def reports(positions):
    return [AgentReport(i, Pos.of(p), window=window(p)) for i, p in positions.items()]


START = {"r1": (0, 0), "r2": (5, 0)}


def test_create_and_step(client):
    s = new_session(client)
    assert s.session.world == "external"
    assert (s.session.width, s.session.height) == (8, 6)
    assert {a.id for a in s.agents} == {"r1", "r2"}
    r = client.step(s.id, 1, reports(START))
    assert (r.seq, r.step) == (1, 1)
    acts = r.by_id()
    assert set(acts) == {"r1", "r2"}
    for rid, a in acts.items():
        assert 0 <= a.action <= 4
        assert a.next == Pos.of(START[rid]).moved(a.action), "next must follow from action"
        assert isinstance(a.after, list)
    state = client.get_session(s.id)
    assert (state.session.seq, state.session.step) == (1, 1)
    client.delete_session(s.id)


def test_same_seq_is_the_same_answer_and_older_is_409(client):
    s = new_session(client)
    first = client.step(s.id, 1, reports(START))
    again = client.step(s.id, 1, reports(START))
    assert again.raw == first.raw
    moved = {a.id: (a.next.row, a.next.col) for a in first.actions}
    client.step(s.id, 2, reports(moved))
    with pytest.raises(ChsError) as e:
        client.step(s.id, 1, reports(START))
    assert e.value.status == 409
    assert client.get_session(s.id).session.step == 2


def test_retry_after_a_lost_answer_steps_once(server, client):
    s = new_session(client)
    host, port = urllib.parse.urlsplit(server.url).netloc.split(":")
    proxy = LosingProxy((host, int(port)), lose=1)
    try:
        flaky = Client(proxy.url, timeout=10)
        with pytest.raises(ChsConnectionError):
            flaky.step(s.id, 1, reports(START))  # applied, but the answer was lost
        proxy.lose = 1
        r = flaky.step(s.id, 1, reports(START), retries=3)  # the same seq again
        assert proxy.forwarded == 3
    finally:
        proxy.close()
    assert r.seq == 1
    # Three deliveries of seq 1, one step taken: the retry got the first answer.
    assert client.get_session(s.id).session.step == 1
    assert client.step(s.id, 1, reports(START)).raw == r.raw


def test_create_retry_makes_one_session(server, client):
    host, port = urllib.parse.urlsplit(server.url).netloc.split(":")
    proxy = LosingProxy((host, int(port)), lose=1)
    try:
        before = {x.id for x in client.list_sessions()}
        s = Client(proxy.url, timeout=10).create_session(ROWS, two_robots(),
                                                          config={"obs_radius": 1}, retries=2)
    finally:
        proxy.close()
    created = {x.id for x in client.list_sessions()} - before
    assert created == {s.id}


def test_a_bad_report_is_a_chs_error_naming_field_and_agent(client):
    s = new_session(client)
    with pytest.raises(ChsError) as e:
        client.step(s.id, 1, [AgentReport("r1", Pos(2, 0))])  # a jump of two cells
    err = e.value
    assert err.status == 422
    assert err.field and err.field.startswith("agents[0]"), err.field
    assert err.agent == "r1"
    assert err.title and err.detail
    assert "422" in str(err) and "agents[0]" in str(err)


def test_unknown_session_is_404(client):
    with pytest.raises(ChsError) as e:
        client.get_session("00000000-0000-4000-8000-000000000000")
    assert e.value.status == 404


def test_unreachable_server_is_a_connection_error():
    c = Client("http://127.0.0.1:9", timeout=2)  # discard port: nothing listens
    with pytest.raises(ChsConnectionError) as e:
        c.health()
    assert e.value.status is None


def test_fleet_changes_goals_hold_and_metrics(client):
    s = new_session(client)
    ack = client.add_agents(s.id, [AgentSpec("r3", Pos(2, 3), Pos(4, 6))])
    assert ack.agents == 3
    client.set_goal(s.id, "r2", (3, 7))
    goals = {a.id: a.goal for a in client.get_session(s.id).agents}
    assert goals["r2"] == Pos(3, 7)
    pos = dict(START, r3=(2, 3))
    reps = reports(pos)
    reps[0].goal = Pos(4, 7)     # a new goal in the step itself
    reps[2].hold = True          # r3 is held: it waits
    r = client.step(s.id, 1, reps)
    assert r.by_id()["r3"].action == 0
    goals = {a.id: a.goal for a in client.get_session(s.id).agents}
    assert goals["r1"] == Pos(4, 7)
    assert client.remove_agent(s.id, "r3").agents == 2
    m = client.metrics(s.id)
    assert m["steps"] == 1 and "step_ms_mean" in m
    with pytest.raises(ChsError) as e:
        client.remove_agent(s.id, "r3")
    assert e.value.status == 404
    client.delete_session(s.id)
    with pytest.raises(ChsError):
        client.get_session(s.id)


def test_session_handle_numbers_steps(client):
    s = client.session(new_session(client).id)
    r1 = s.step(reports(START))
    moved = {a.id: (a.next.row, a.next.col) for a in r1.actions}
    r2 = s.step(reports(moved))
    assert (r1.seq, r2.seq, s.seq) == (1, 2, 2)
    assert s.get_session().session.step == 2


def test_robots_that_turn_drive_the_way_they_face(client):
    """`config.motion: "rotate"`: headings in the specs, reports and answers; every
    `forward` leads one cell the way the robot faces, a turn keeps it in its cell."""
    from chs_client import AHEAD, COMMANDS, turned
    specs = [AgentSpec("r1", Pos(0, 0), Pos(5, 7), heading="S"),
             AgentSpec("r2", Pos(5, 0), Pos(0, 7), heading="W")]
    s = client.create_session(ROWS, specs, config={"obs_radius": 1, "motion": "rotate"})
    at = {"r1": (Pos(0, 0), "S"), "r2": (Pos(5, 0), "W")}
    turns = 0
    for seq in range(1, 40):
        reps = [AgentReport(i, p, window=window((p.row, p.col)), heading=h)
                for i, (p, h) in at.items()]
        r = client.step(s.id, seq, reps)
        for a in r.actions:
            p, h = at[a.id]
            assert a.action_name == COMMANDS[a.action]
            if a.action_name == "forward":
                dr, dc = AHEAD[h]
                assert a.next == Pos(p.row + dr, p.col + dc)
            else:
                assert a.next == p
                turns += a.action_name.startswith("turn")
            assert a.heading == turned(h, a.action_name)
            at[a.id] = (a.next, a.heading)
        if at["r1"][0] == Pos(5, 7) and at["r2"][0] == Pos(0, 7):
            break
    assert at["r1"][0] == Pos(5, 7) and at["r2"][0] == Pos(0, 7), at
    assert turns > 0
    assert {a.heading for a in client.get_session(s.id).agents} <= set("NESW")
    client.delete_session(s.id)
