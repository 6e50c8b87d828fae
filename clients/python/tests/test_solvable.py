"""The unsolvability proof (`chs_client.solvable`) on hand-made pockets, and on the POGEMA
instances it was written for (seeds 9016 and 9056 at 20x20 / 30 % / 64 agents, 9012 at
40x40 / 30 % / 128 agents with arrived robots staying)."""

from pogema import GridConfig, pogema_v0

from chs_client.solvable import unsolvable_agents

# A pocket of four cells in a line (row 1, columns 1-4), walled in.
POCKET = [
    [1, 1, 1, 1, 1, 1],
    [1, 0, 0, 0, 0, 1],
    [1, 1, 1, 1, 1, 1],
]


def test_two_agents_that_must_pass_each_other_in_a_line_are_unsolvable():
    # a0 at the end bound for the mouth, a1 between bound for the end.
    starts, goals = [(1, 4), (1, 3)], [(1, 1), (1, 4)]
    assert unsolvable_agents(POCKET, starts, goals, "finish") == [0, 1]
    assert unsolvable_agents(POCKET, starts, goals, "nothing") == [0, 1]


def test_goals_in_order_are_solvable():
    starts, goals = [(1, 3), (1, 4)], [(1, 1), (1, 2)]
    assert unsolvable_agents(POCKET, starts, goals, "finish") == []
    assert unsolvable_agents(POCKET, starts, goals, "nothing") == []


def test_leaving_on_arrival_can_make_a_pocket_solvable():
    # a0 at the end bound for the second cell, a1 at the mouth bound for the third: with
    # arrived robots staying the order cannot flip; a0 leaving at its goal lets a1 through.
    starts, goals = [(1, 4), (1, 1)], [(1, 2), (1, 3)]
    assert unsolvable_agents(POCKET, starts, goals, "finish") == []
    assert unsolvable_agents(POCKET, starts, goals, "nothing") == [0, 1]


def test_a_cycle_is_never_claimed_unsolvable():
    # A 2x2 block: agents may rotate around it, which the proof does not search.
    ring = [[1, 1, 1, 1], [1, 0, 0, 1], [1, 0, 0, 1], [1, 1, 1, 1]]
    assert unsolvable_agents(ring, [(1, 1), (1, 2)], [(1, 2), (1, 1)], "nothing") == []


def _instance(size, agents, seed, on_target):
    env = pogema_v0(GridConfig(size=size, density=0.3, num_agents=agents, seed=seed,
                               on_target=on_target, obs_radius=4))
    env.reset(seed=seed)
    g = env.unwrapped.grid
    return (g.get_obstacles(ignore_borders=True), g.get_agents_xy(ignore_borders=True),
            g.get_targets_xy(ignore_borders=True), on_target)


def test_the_pogema_instances_it_was_written_for():
    assert unsolvable_agents(*_instance(20, 64, 9016, "finish")) == [9, 44]
    assert unsolvable_agents(*_instance(20, 64, 9056, "finish")) == [40, 60]
    assert unsolvable_agents(*_instance(40, 128, 9012, "nothing")) == [6, 124]
    assert unsolvable_agents(*_instance(40, 128, 9012, "finish")) == []
    assert unsolvable_agents(*_instance(20, 64, 9000, "finish")) == []
