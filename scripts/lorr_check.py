#!/usr/bin/env python3
"""Checks a LoRR output JSON written by `chs bench --lorr-output` against the instance, by
the League of Robot Runners 2023 Start-Kit's rules, written again here independently of
chs (tag `2023-archive` of MAPF-Competition/Start-Kit):

- the map: `@` and `T` block, anything else is floor (`Grid.cpp`);
- agents and tasks: a count line, then one cell index per line (`read_int_vec`);
- tasks: `roundrobin` (`InfAssignSystem::update_tasks`): robot k's c-th task is
  tasks[(c * n + k) % len], ids in assignment order, robots in index order per timestep;
  a task is finished when its robot stands on it after a move (`BaseSystem::move`);
- every executed joint action valid (`ActionModelWithRotate::is_valid`): no move off the
  map or into an obstacle, no vertex conflict, no edge (swap) conflict.

The Start-Kit's own evaluation mode replays only the rotating model's letters (F, R, C,
W), so grid moves (PlanViz's `MAPF` model: U = row - 1, D, L, R, W, T) are replayed here,
and so are the rotating model's (`MAPF_T`, `--motion rotate`: F forward the way the robot
faces, R clockwise, C counter-clockwise, W; every robot starts facing east, the Start-Kit's
orientation 0, `ActionModelWithRotate::result_state`).

    python3 scripts/lorr_check.py INSTANCE.json OUTPUT.json

Exits 0 when the output holds together and prints the recounted tasks.
"""
import json
import os
import sys

MOVES = {"U": (-1, 0), "D": (1, 0), "L": (0, -1), "R": (0, 1), "W": (0, 0), "T": (0, 0)}
# The Start-Kit's orientations: 0 east, 1 south, 2 west, 3 north.
AHEAD = [(0, 1), (1, 0), (0, -1), (-1, 0)]


def step_of(model, letter, heading):
    """The (d_row, d_col) and the new heading of one letter under `model`."""
    if model == "MAPF":
        return MOVES[letter], heading
    if letter == "F":
        return AHEAD[heading], heading
    if letter == "R":
        return (0, 0), (heading + 1) % 4
    if letter == "C":
        return (0, 0), (heading + 3) % 4
    assert letter in "WT", f"{letter!r} is no MAPF_T action"
    return (0, 0), heading


def ints(path, take=None):
    lines = [l.strip() for l in open(path) if l.strip() and not l.startswith("#")]
    n = int(lines[0].split(",")[0])
    n = n if take is None else take
    return [int(l.split(",")[0]) for l in lines[1 : n + 1]]


def read_instance(path):
    inst = json.load(open(path))
    base = os.path.dirname(path)
    rows = open(os.path.join(base, inst["mapFile"])).read().splitlines()
    height, width = int(rows[1].split()[1]), int(rows[2].split()[1])
    grid = [[c in "@T" for c in row[:width]] for row in rows[4 : 4 + height]]
    agents = ints(os.path.join(base, inst["agentFile"]), inst["teamSize"])
    tasks = ints(os.path.join(base, inst["taskFile"]))
    assert inst.get("taskAssignmentStrategy") == "roundrobin", "only roundrobin is checked"
    return grid, width, agents, tasks


def replay(grid, width, agents, tasks, out):
    """Replays the actual paths; returns (finished, events, task cells, faults)."""
    n, height = len(agents), len(grid)
    paths = [p.split(",") if p else [] for p in out["actualPaths"]]
    steps = len(paths[0]) if paths else 0
    assert all(len(p) == steps for p in paths), "paths of different lengths"
    pos = [divmod(a, width) for a in agents]
    heading = [0] * n
    model = out["actionModel"]
    counter, cells, current = [0] * n, [], [None] * n
    events = [[] for _ in range(n)]

    def assign(k, t):
        loc = tasks[(counter[k] * n + k) % len(tasks)]
        counter[k] += 1
        current[k] = len(cells)
        cells.append(loc)
        events[k].append([current[k], t, "assigned"])

    for k in range(n):
        assign(k, 0)
    finished, faults = 0, []
    for t in range(1, steps + 1):
        nxt = []
        for k in range(n):
            (dr, dc), heading[k] = step_of(model, paths[k][t - 1], heading[k])
            nxt.append((pos[k][0] + dr, pos[k][1] + dc))
        vertex, edge = {}, {}
        for k in range(n):
            r, c = nxt[k]
            if not (0 <= r < height and 0 <= c < width) or grid[r][c]:
                faults.append([k, -1, t, "unallowed move"])
                break
            if nxt[k] in vertex:
                faults.append([k, vertex[nxt[k]], t, "vertex conflict"])
                break
            if (pos[k], nxt[k]) in edge:
                faults.append([k, edge[(pos[k], nxt[k])], t, "edge conflict"])
                break
            vertex[nxt[k]] = k
            edge[(nxt[k], pos[k])] = k
        pos = nxt
        done = [k for k in range(n) if pos[k][0] * width + pos[k][1] == cells[current[k]]]
        for k in done:
            events[k].append([current[k], t, "finished"])
            finished += 1
        for k in done:
            assign(k, t)
    return finished, events, cells, faults, steps


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    grid, width, agents, tasks = read_instance(sys.argv[1])
    out = json.load(open(sys.argv[2]))
    problems = []
    if out["teamSize"] != len(agents):
        problems.append(f"teamSize {out['teamSize']}, the instance has {len(agents)}")
    starts = [[a // width, a % width, "E"] for a in agents]
    if out["start"] != starts:
        problems.append("start differs from the instance's agents")
    finished, events, cells, faults, steps = replay(grid, width, agents, tasks, out)
    if faults:
        problems.append(f"executed actions break the rules: {faults[:3]}")
    if out["numTaskFinished"] != finished:
        problems.append(f"numTaskFinished {out['numTaskFinished']}, recounted {finished}")
    if out["events"] != events:
        problems.append("events differ from the recount")
    if [[i, c // width, c % width] for i, c in enumerate(cells)] != out["tasks"]:
        problems.append("tasks differ from the recount")
    if out["sumOfCost"] != len(agents) * steps or out["makespan"] != steps:
        problems.append("sumOfCost or makespan differ from teamSize * steps and steps")
    if out["actionModel"] not in ("MAPF", "MAPF_T"):
        problems.append(f"actionModel {out['actionModel']!r}: this check replays MAPF and MAPF_T")
    print(f"{steps} steps, {finished} tasks finished, {len(out['errors'])} refused or late "
          f"steps, AllValid {out['AllValid']}")
    for p in problems:
        print("problem:", p)
    sys.exit(1 if problems else 0)


if __name__ == "__main__":
    main()
