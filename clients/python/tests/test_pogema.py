"""POGEMA episodes played through the live service with the real `pogema` package:
one-shot (`finish`: arrived agents are removed from the session) and lifelong
(`restart`: new targets travel in the step reports), scored by POGEMA's own metrics."""

import pytest

pogema = pytest.importorskip("pogema", reason="pip install pogema==1.4.0")
from pogema import GridConfig, pogema_v0  # noqa: E402

from chs_client.pogema import ACTION_MAP, check_action_order, play  # noqa: E402


def env(on_target, seed=0, **kw):
    cfg = dict(size=16, density=0.2, num_agents=8, seed=seed, on_target=on_target,
               max_episode_steps=64, obs_radius=4)
    cfg.update(kw)
    return pogema_v0(GridConfig(**cfg))


def test_action_order_matches_pogema():
    gc = GridConfig()
    check_action_order(gc)  # raises if pogema's MOVES differ from chs's actions
    assert [list(m) for m in gc.MOVES] == [[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]]
    assert ACTION_MAP == (0, 1, 2, 3, 4)


def test_finish_episode(client):
    r = play(env("finish"), client)
    assert set(r.metrics) >= {"CSR", "ISR", "ep_length"}, r.metrics
    assert 0 < r.metrics["ISR"] <= 1 and r.metrics["CSR"] in (0.0, 1.0)
    assert 1 <= r.steps <= 64
    # Agents POGEMA hid on arrival were removed from the session (all but those that
    # arrived on the last step, after which no step is sent).
    assert len(set(r.removed)) == len(r.removed) <= round(r.metrics["ISR"] * 8)
    assert r.service["steps"] == r.steps
    if r.metrics["CSR"] == 1.0:
        assert r.steps < 64 and len(r.removed) >= 1


def test_finish_episode_without_the_floor_plan(client):
    r = play(env("finish", seed=3), client, known_map=False)
    assert set(r.metrics) >= {"CSR", "ISR", "ep_length"}
    assert r.metrics["ISR"] > 0


def test_lifelong_reports_pogema_throughput(client):
    r = play(env("restart"), client)
    assert r.steps == 64
    assert r.metrics["avg_throughput"] > 0, r.metrics
    assert r.goals_sent > 0 and not r.removed
    # POGEMA counts each reached target; every one of them became a goal in a report,
    # except targets reached on the very last step.
    assert r.goals_sent >= r.metrics["avg_throughput"] * 64 - 8


def test_sequential_plans_are_what_pogema_executes(client):
    total = 0
    for seed in range(3):
        total += play(env("restart", seed=seed), client).disagreements
    assert total == 0


def test_the_simultaneous_executor_holds_a_train_behind_a_failed_robot():
    from chs_client.pogema import execute_simultaneous
    # Three robots in a row moving right, each following the one ahead (`after`).
    pos = [(0, 2), (0, 1), (0, 0)]
    acts = [4, 4, 4]
    after = [[], [0], [1]]
    ok = execute_simultaneous(pos, acts, after, [False] * 3)
    assert ok.actions == [4, 4, 4] and ok.collisions == 0 and ok.held == 0
    # The leader fails: nobody behind it moves, and nothing collides.
    held = execute_simultaneous(pos, acts, after, [True, False, False])
    assert held.actions == [0, 0, 0]
    assert (held.failed, held.held, held.collisions) == (1, 2, 0)


def test_the_simultaneous_executor_counts_every_collision():
    from chs_client.pogema import execute_simultaneous
    # Two robots into one cell.
    two = execute_simultaneous([(0, 0), (0, 2)], [4, 3], [[], []], [False, False])
    assert two.collisions == 2 and two.actions == [0, 0]
    # A robot into the cell of one that stays, with no `after` to wait on.
    into = execute_simultaneous([(0, 0), (0, 1)], [4, 0], [[], []], [False, False])
    assert into.collisions == 1 and into.actions == [0, 0]
    # A swap.
    swap = execute_simultaneous([(0, 0), (0, 1)], [4, 3], [[], []], [False, False])
    assert swap.collisions == 2
    # A follower that did not wait for its failed leader drives into it.
    blind = execute_simultaneous([(0, 1), (0, 0)], [4, 4], [[], []], [True, False])
    assert blind.collisions == 1
    # A robot that left the floor occupies nothing.
    gone = execute_simultaneous([(0, 0), (0, 1)], [4, 0], [[], []], [False, False],
                                present=[True, False])
    assert gone.collisions == 0 and gone.actions == [4, 0]


@pytest.mark.parametrize("on_target", ["finish", "nothing"])
@pytest.mark.parametrize("delay", [0.0, 0.3])
def test_simultaneous_plans_executed_by_robots_that_fail_never_collide(client, on_target,
                                                                        delay):
    for seed in range(3):
        e = env(on_target, seed=seed, collision_system="soft", max_episode_steps=192,
                num_agents=12)
        r = play(e, client, execution="simultaneous", delay=delay, known_map=False)
        assert r.collisions == 0, (seed, r)
        assert r.disagreements == 0, (seed, r)
        assert r.metrics["CSR"] == 1.0, (seed, r.metrics)
        if delay > 0:
            assert r.failed_moves > 0
        else:
            assert r.failed_moves == 0


def test_simultaneous_execution_needs_the_soft_rule_underneath(client):
    with pytest.raises(ValueError, match="collision_system='soft'"):
        play(env("finish"), client, execution="simultaneous")
    with pytest.raises(ValueError, match="delay is for"):
        play(env("finish"), client, delay=0.1)
