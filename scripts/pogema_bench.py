"""The paper's table measured as a POGEMA user measures it: real `pogema` (1.4.0) generates
each instance, executes every joint action and scores the episode, while a live `chs serve`
plans through the Python adapter (`chs_client.pogema.play`) over REST.

It exists because the in-process `chs bench` shares the planner's own simulator: this is
the check from outside, with POGEMA's own collision rule (`priority`, the one the
adapter's default `execution: sequential` plans for) and POGEMA's own metrics.

    .tools/pyclient/bin/python scripts/pogema_bench.py --agents 64,128 --seeds 20 \
        --first-seed 9000 [--unknown-map] [--on-target finish|nothing] [--json out.json]
    python3 scripts/pogema_bench.py --render out.json [more.json ...]   # a markdown table

Prints one row per cell: CSR (the paper's SR), the episodes proven unsolvable
(`chs_client.solvable`: POGEMA does not check that agents can pass each other) and the CSR
of the others, ISR, EL (steps until every agent arrived,
the step limit when not all did), POGEMA's `ep_length`, and the steps where POGEMA's move
differed from the one chs announced (`disagree`, 0 when the plan is what POGEMA executes).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

# The paper's CHS on 40x40 (SR, EL), POGEMA's `priority` rule, `finish`.
PAPER_CHS_40 = {
    (0.0, 8): (1, 45.50), (0.0, 16): (1, 52.73), (0.0, 32): (1, 58.09),
    (0.0, 64): (1, 64.07), (0.0, 128): (1, 69.13),
    (0.15, 8): (1, 50.34), (0.15, 16): (1, 55.21), (0.15, 32): (1, 61.74),
    (0.15, 64): (1, 68.40), (0.15, 128): (0.98, 85.85),
    (0.3, 8): (1, 85.04), (0.3, 16): (0.99, 95.86), (0.3, 32): (0.97, 105.19),
    (0.3, 64): (0.99, 131.70), (0.3, 128): (0.94, 207.51),
}


def render(paths):
    """One markdown table per file: a row per cell, the paper's CHS beside (40x40, finish)."""
    out = []
    for path in paths:
        cells = json.load(open(path))
        if not cells:
            continue
        c0 = cells[0]
        if c0.get("map"):
            out.append(_render_map(path, cells))
            continue
        delay = f", delay {c0['delay']}" if c0.get("delay") else ""
        out.append(f"`{c0['execution']}` execution{delay}, `on_target: {c0['on_target']}`, "
                   f"{'floor plan known' if c0['known_map'] else 'nothing known up front'}, "
                   f"{c0.get('size', 40)}x{c0.get('size', 40)} (`{os.path.basename(path)}`):\n")
        out.append("| density | agents | episodes | CSR | proven unsolvable | CSR of the rest "
                   "| ISR | EL | POGEMA ep_length "
                   "| moves POGEMA did not carry out | collisions | paper CHS SR / EL |")
        out.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
        for c in cells:
            eps = c["episodes"]
            m = lambda k: statistics.mean(r[k] for r in eps)  # noqa: E731
            paper = PAPER_CHS_40.get((round(c["density"], 2), c["agents"]))
            paper = (f"{paper[0]:.2f} / {paper[1]:.1f}"
                     if paper and c.get("size", 40) == 40 and c["on_target"] == "finish" else "")
            out.append(f"| {c['density']:.2f} | {c['agents']} | {len(eps)} | {m('csr'):.2f} "
                       f"| {_unsolvable(eps)} | {_csr_of_rest(eps)} "
                       f"| {m('isr'):.3f} | {m('el'):.1f} | {m('ep_length'):.1f} "
                       f"| {sum(r['disagreements'] for r in eps)} "
                       f"| {sum(r.get('collisions', 0) for r in eps)} | {paper} |")
        out.append("")
    return "\n".join(out)


def _render_map(path, cells) -> str:
    """A fixed map's cells: POGEMA's average throughput (lifelong) or CSR per agent count."""
    c0 = cells[0]
    life = c0["on_target"] == "restart"
    metric = "throughput" if life else "csr"
    delay = f", delay {c0['delay']}" if c0.get("delay") else ""
    lines = [f"`{c0['execution']}` execution{delay}, `on_target: {c0['on_target']}`, "
             f"{c0['map']}, radius {c0['obs_radius']}, {c0['max_steps']} steps, "
             f"{'floor plan known' if c0['known_map'] else 'nothing known up front'} "
             f"(`{os.path.basename(path)}`):\n",
             f"| agents | episodes | {'throughput' if life else 'CSR'} | goals sent "
             "| moves POGEMA did not carry out | collisions |",
             "|---|---|---|---|---|---|"]
    for c in cells:
        eps = c["episodes"]
        lines.append(f"| {c['agents']} | {len(eps)} | {statistics.mean(r[metric] for r in eps):.3f} "
                     f"| {sum(r['goals_sent'] for r in eps)} "
                     f"| {sum(r['disagreements'] for r in eps)} "
                     f"| {sum(r['collisions'] for r in eps)} |")
    return "\n".join(lines) + "\n"


def _unsolvable(eps) -> str:
    """Episodes proven unsolvable (`chs_client.solvable`); `-` where the file predates the check."""
    if any("unsolvable" not in r for r in eps):
        return "-"
    return str(sum(1 for r in eps if r["unsolvable"]))


def _csr_of_rest(eps) -> str:
    """CSR over the episodes not proven unsolvable."""
    if any("unsolvable" not in r for r in eps):
        return "-"
    rest = [r["csr"] for r in eps if not r["unsolvable"]]
    return f"{statistics.mean(rest):.2f}" if rest else "-"


def cell(client, args, n, density):
    from pogema import GridConfig, pogema_v0

    from chs_client.pogema import play
    from chs_client.solvable import unsolvable_agents
    rows = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        # `simultaneous` is executed by the adapter (after, delays, collisions counted) on
        # top of POGEMA's soft rule; `sequential` by POGEMA's priority rule itself.
        rule = "soft" if args.execution == "simultaneous" else "priority"
        gc = GridConfig(size=args.size, density=density, num_agents=n, seed=seed,
                        on_target=args.on_target, max_episode_steps=args.max_steps,
                        obs_radius=args.obs_radius, collision_system=rule)
        env = pogema_v0(gc)
        env.reset(seed=seed)
        grid = env.unwrapped.grid
        stuck = unsolvable_agents(grid.get_obstacles(ignore_borders=True),
                                  grid.get_agents_xy(ignore_borders=True),
                                  grid.get_targets_xy(ignore_borders=True), args.on_target)
        r = play(env, client, seed=seed, execution=args.execution,
                 known_map=not args.unknown_map, delay=args.delay)
        rows.append({"seed": seed, "csr": r.metrics.get("CSR", 0.0),
                     "unsolvable": stuck,
                     "isr": r.metrics.get("ISR", 0.0),
                     "el": r.steps if r.metrics.get("CSR", 0.0) == 1.0 else args.max_steps,
                     "ep_length": r.metrics.get("ep_length", float("nan")),
                     "disagreements": r.disagreements, "collisions": r.collisions,
                     "failed_moves": r.failed_moves, "wall_s": r.wall_s})
    return rows


def lifelong_cell(client, args, n, text):
    """One cell on a fixed POGEMA map: each episode's throughput and execution counts."""
    from pogema import GridConfig, pogema_v0

    from chs_client.pogema import play
    rows = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        rule = "soft" if args.execution == "simultaneous" else "priority"
        gc = GridConfig(map=text, num_agents=n, seed=seed, on_target=args.on_target,
                        max_episode_steps=args.max_steps, obs_radius=args.obs_radius,
                        collision_system=rule)
        r = play(pogema_v0(gc), client, seed=seed, execution=args.execution,
                 known_map=not args.unknown_map, delay=args.delay)
        rows.append({"seed": seed, "throughput": r.metrics.get("avg_throughput", float("nan")),
                     "csr": r.metrics.get("CSR", float("nan")),
                     "goals_sent": r.goals_sent, "disagreements": r.disagreements,
                     "collisions": r.collisions, "failed_moves": r.failed_moves,
                     "wall_s": r.wall_s})
    return rows


def lifelong_main(args) -> int:
    """`--map`: the cells of each agent count on that map (lifelong with `restart`)."""
    from chs_client.server import LocalServer
    text = open(args.map).read()
    name = os.path.basename(args.map).split(".")[0]
    out = []
    metric = "throughput" if args.on_target == "restart" else "csr"
    print(f"{'map':>16} {'agents':>6} {'eps':>4} {metric:>10} {'disagree':>8} {'collide':>7} "
          f"{'s/ep':>6}")
    with LocalServer(args.bin) as srv:
        client = srv.client()
        for n in [int(a) for a in args.agents.split(",")]:
            t = time.monotonic()
            rows = lifelong_cell(client, args, n, text)
            print(f"{name:>16} {n:6d} {len(rows):4d} "
                  f"{statistics.mean(r[metric] for r in rows):10.3f} "
                  f"{sum(r['disagreements'] for r in rows):8d} "
                  f"{sum(r['collisions'] for r in rows):7d} "
                  f"{(time.monotonic() - t) / len(rows):6.1f}", flush=True)
            out.append({"map": name, "agents": n, "execution": args.execution,
                        "delay": args.delay, "on_target": args.on_target,
                        "obs_radius": args.obs_radius, "max_steps": args.max_steps,
                        "known_map": not args.unknown_map, "episodes": rows})
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


def main() -> int:
    if len(sys.argv) > 2 and sys.argv[1] == "--render":
        print(render(sys.argv[2:]))
        return 0
    from pogema import GridConfig, pogema_v0  # noqa: F401 (checked before the server starts)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bin", default="target/release/chs")
    ap.add_argument("--size", type=int, default=40)
    ap.add_argument("--density", default="0.3")
    ap.add_argument("--agents", default="64,128")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=9000)
    ap.add_argument("--max-steps", type=int, default=None)
    ap.add_argument("--execution", default="sequential", choices=["sequential", "simultaneous"])
    ap.add_argument("--on-target", default="finish", choices=["finish", "nothing", "restart"],
                    help="restart: lifelong (each agent gets a new target on arrival), with "
                         "--map; the cell's metric is POGEMA's avg_throughput")
    ap.add_argument("--map", default=None,
                    help="a POGEMA map file (`.` free, `#` or `!` blocked, `@` start and `$` "
                         "target pools), e.g. ../shared/maps/wfi_warehouse.pogema.txt, instead "
                         "of a random --size / --density map")
    ap.add_argument("--obs-radius", type=int, default=None,
                    help="the agents' view radius (default 4; 5 with --map, as pogema-benchmark)")
    ap.add_argument("--delay", type=float, default=0.0,
                    help="simultaneous only: each robot fails to move in a step with this "
                         "probability (the adapter's executor)")
    ap.add_argument("--unknown-map", action="store_true",
                    help="send an all-free floor plan: chs knows only what the windows show")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if args.on_target == "restart" and not args.map:
        ap.error("--on-target restart needs --map (lifelong runs are on a fixed floor)")
    if args.obs_radius is None:
        args.obs_radius = 5 if args.map else 4
    if args.max_steps is None:
        args.max_steps = 256 if args.map else {20: 256, 40: 320, 80: 480}.get(args.size, 320)
    if args.map:
        return lifelong_main(args)
    out = []
    print(f"{'dens':>5} {'agents':>6} {'eps':>4} {'CSR':>5} {'unsol':>5} {'rest':>5} "
          f"{'ISR':>6} {'EL':>7} "
          f"{'ep_length':>9} {'disagree':>8} {'collide':>7} {'s/ep':>6}")
    from chs_client.server import LocalServer
    with LocalServer(args.bin) as srv:
        client = srv.client()
        for density in [float(d) for d in args.density.split(",")]:
            for n in [int(a) for a in args.agents.split(",")]:
                t = time.monotonic()
                rows = cell(client, args, n, density)
                m = lambda k: statistics.mean(r[k] for r in rows)  # noqa: E731
                print(f"{density:5.2f} {n:6d} {len(rows):4d} {m('csr'):5.2f} "
                      f"{_unsolvable(rows):>5} {_csr_of_rest(rows):>5} {m('isr'):6.3f} "
                      f"{m('el'):7.2f} {m('ep_length'):9.2f} "
                      f"{sum(r['disagreements'] for r in rows):8d} "
                      f"{sum(r['collisions'] for r in rows):7d} "
                      f"{(time.monotonic() - t) / len(rows):6.1f}", flush=True)
                out.append({"density": density, "agents": n, "execution": args.execution,
                            "size": args.size, "delay": args.delay,
                            "on_target": args.on_target, "known_map": not args.unknown_map,
                            "episodes": rows})
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
