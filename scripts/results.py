#!/usr/bin/env python3
"""Renders docs/results.md from the JSON files that `chs bench --json` wrote.

Usage: scripts/results.py OUT.md "Section title=run.json[+more.json][,charts/dir]" ...
Each section becomes one table per (map, collision, knowledge), rows labelled by the run's
variant (`chs bench --label`) or policy, with the paper's 40x40 numbers beside each cell
where known. Lifelong runs (`--on-target restart`) get throughput, step-time quantiles and
memory instead of SR and EL, with the published pogema-benchmark numbers beside them where
known; several JSON files joined by `+` make one section (one process per policy, so that
each policy's memory is its own). A last section checks the `chs` rows against the targets (SR >= 0.99, EL no
worse than the paper's CHS, zero conflicts) and lists every miss. Standard library only.
"""
import json
import os
import sys


def table(rows):
    head = ("| density | agents | variant | SR | SR 95% CI | ISR | EL | mean arrival | lower bound "
            "| conflicts | ms/step | paper CHS SR / EL | paper SCRIMP SR / EL |")
    out = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in sorted(rows, key=lambda r: (r["density"], r["agents"], r["label"])):
        p = r.get("paper")
        chs = f"{p['chs_sr']:.2f} / {p['chs_el']:.1f}" if p else "-"
        scrimp = f"{p['scrimp_sr']:.2f} / {p['scrimp_el']:.1f}" if p else "-"
        lo, hi = r["sr_ci95"]
        out.append(
            f"| {r['density']:.2f} | {r['agents']} | {r['label']} | {r['sr']:.2f} | [{lo:.2f}, {hi:.2f}] | "
            f"{r['isr']:.3f} | {r['el']:.1f} | {r['mean_arrival']:.1f} | {r['lower_bound']:.1f} | "
            f"{r['conflicts']:.2f} | {r['plan_ms_per_step']:.3f} | {chs} | {scrimp} |"
        )
    return "\n".join(out)


# Published lifelong throughput (goals per step) on pogema-benchmark's wfi_warehouse:
# CognitiveAISystems/pogema-benchmark, `raw_data_LMAPF` (256 steps, 128 seeds, soft
# collisions, POGEMA's start and target pools). {(map, agents): [(method, throughput)]}
PUBLISHED = {
    ("wfi_warehouse", 128): [("RHCR", 3.49), ("Follower", 3.15), ("MATS-LP", 1.83)],
    ("wfi_warehouse", 192): [("RHCR", 1.57), ("Follower", 3.94), ("MATS-LP", 1.91)],
}
PUBLISHED_SOURCE = "pogema-benchmark `raw_data_LMAPF` (256 steps, 128 seeds, soft collisions)"


def mib(b):
    return f"{b / (1 << 20):.1f}" if b else "-"


def lifelong_table(rows):
    """Rows of a `restart` run: throughput (goals reached per step, POGEMA's avg_throughput),
    planning time per step (mean, p50, p99, the slowest step) and the peak resident memory;
    the published numbers of other methods on the same map and fleet size as rows of their own."""
    head = ("| agents | variant | episodes | throughput | goals per episode | ms/step | p50 ms | p99 ms "
            "| max ms | peak RSS MiB |")
    out = [head, "|" + "---|" * (head.count("|") - 1)]
    entries = [(r["agents"], 0, r["label"], r) for r in rows]
    seen = set()
    for r in rows:
        key = (r["map"], r["agents"])
        if key in PUBLISHED and key not in seen:
            seen.add(key)
            entries += [(r["agents"], 1, f"{m} (published)", t) for m, t in PUBLISHED[key]]
    for agents, kind, label, r in sorted(entries, key=lambda e: (e[0], e[1], e[2])):
        if kind:
            out.append(f"| {agents} | {label} | 128 | {r:.2f} | - | - | - | - | - | - |")
            continue
        out.append(
            f"| {agents} | {label} | {r['episodes']} | {r['throughput']:.3f} | {r.get('goals_reached', 0):.1f} | "
            f"{r['plan_ms_per_step']:.3f} | {r.get('plan_ms_p50', 0):.3f} | {r.get('plan_ms_p99', 0):.3f} | "
            f"{r['plan_ms_max_step']:.1f} | {mib(r.get('peak_rss_bytes', 0))} |"
        )
    if seen:
        out += ["", f"Published rows: {PUBLISHED_SOURCE}."]
    return "\n".join(out)


def physical_table(rows):
    """Rows under `simultaneous` execution: what delays cost (SR, EL, throughput) and the
    collisions they caused (a robot driven into another: the number that must be 0)."""
    head = ("| density | agents | variant | SR | SR 95% CI | EL | mean arrival | throughput "
            "| collisions | failed moves | conflicts | ms/step |")
    out = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in sorted(rows, key=lambda r: (r["density"], r["agents"], r["label"])):
        lo, hi = r["sr_ci95"]
        out.append(
            f"| {r['density']:.2f} | {r['agents']} | {r['label']} | {r['sr']:.2f} | [{lo:.2f}, {hi:.2f}] | "
            f"{r['el']:.1f} | {r['mean_arrival']:.1f} | {r.get('throughput', 0):.3f} | "
            f"{r.get('collisions', 0):.2f} | {r.get('failed_moves', 0):.1f} | {r['conflicts']:.2f} | "
            f"{r['plan_ms_per_step']:.3f} |"
        )
    return "\n".join(out)


def trains(groups, sequential, simultaneous):
    """`chs` planned for simultaneous execution (moves into occupied cells wait for their
    occupant, `after`) beside `chs` planned for POGEMA's sequential `priority` rule, on the
    same instances of the paper's 40x40 table."""
    seq = {k[2:]: v for k, v in groups.items() if k[0] == sequential and k[1] == "chs"}
    out = []
    for key, eps in sorted(groups.items()):
        if key[0] != simultaneous or not key[1].startswith("chs"):
            continue
        base = seq.get(key[2:][:3] + ("priority",) + key[2:][4:])
        if not base or not set(eps) <= set(base):
            continue
        sr, el = score(list(eps.values()))
        bsr, bel = score([base[s] for s in eps])
        out.append(f"| {key[3]:.2f} | {key[4]} | {len(eps)} | {bsr:.2f} | {bel:.1f} | {sr:.2f} | "
                   f"{el:.1f} | {el / bel:.3f} |")
    if not out:
        return []
    return [
        "## Trains: simultaneous execution beside sequential, the paper's 40x40 table",
        "",
        "`chs` planned for real robots that move at once (a move into an occupied cell waits for",
        "its occupant: the `after` of the API), executed by the simulator's `simultaneous`",
        "system, beside `chs` planned for and executed by POGEMA's sequential `priority` rule, on",
        "the same instances. EL ratio: simultaneous over sequential (the target: at most 1.10).",
        "",
        "| density | agents | instances | sequential SR | sequential EL | simultaneous SR | simultaneous EL | EL ratio |",
        "|---|---|---|---|---|---|---|---|",
    ] + out + [""]


def command_of(doc):
    words = doc["command"].split()
    words[0] = "chs"
    out = []
    skip = False
    for w in words:
        if skip:
            skip = False
        elif w == "--json":
            skip = True
        else:
            out.append(w)
    return " ".join(out)


def main():
    out_path, sections = sys.argv[1], sys.argv[2:]
    parts = [
        "# Results",
        "",
        "Generated by `bash scripts/reproduce.sh` (do not edit by hand). Unless a section says",
        "otherwise a cell is 100 instances (seeds 0-99). SR: fraction of instances where every",
        "agent arrived, with a Wilson 95 % interval. EL: the paper's episode length (steps until",
        "all arrived, or the step limit). Mean arrival: POGEMA's `ep_length`. Lower bound: the",
        "longest true shortest start-goal distance, agents ignored. Conflicts: vertex and swap",
        "conflicts per episode in the joint actions the policy asked for. Instances put the whole",
        "fleet in the map's largest connected area (`maps::place_agents`); the paper's numbers",
        "(its Table 2, 40x40 only) come from its own instances, so compare with care.",
        "Tables under `simultaneous` execution (real robots moving at once, a move into an",
        "occupied cell waiting for its occupant) show throughput (goals reached per step),",
        "collisions (pairs of robots that moved into one cell: the number that must be 0) and",
        "failed moves (moves a robot failed to carry out: `--delay`, `--freeze`) per episode.",
        "Lifelong tables (`--on-target restart`: a robot gets a new goal on arrival, nobody is",
        "ever done, so SR and EL say nothing) show throughput (goals reached per step, POGEMA's",
        "`avg_throughput`), the planning time per step (mean, p50, p99 by nearest rank over every",
        "step of the cell, the slowest step) and the peak resident memory of the process during",
        "an episode (`VmHWM`, reset before each episode: with one worker thread it is that",
        "episode's peak, the model and the runtime included).",
        "The defaults were tuned on other seeds than these tables': 1000-1299 and 2000-2299 at",
        "40x40 (the progress ranking, the contraflow weight), 1000-1031 on wfi_warehouse and",
        "1048-1143 at 40x40 (the graded ranking of lifelong fleets, 2026-12-22); no table here",
        "uses them.",
        "",
    ]
    chs_rows = []
    all_rows, episodes = [], []
    for spec in sections:
        title, _, files = spec.partition("=")
        paths, _, charts = files.partition(",")
        docs = [json.load(open(p)) for p in paths.split("+")]
        rows = [r for d in docs for r in d["summary"]]
        all_rows += rows
        episodes += [(title, e) for d in docs for e in d["episodes"]]
        parts += [f"## {title}", ""]
        parts += [f"`{command_of(d)}`" + ("  " if k + 1 < len(docs) else "") for k, d in enumerate(docs)] + [""]
        groups = {}
        for r in rows:
            groups.setdefault((r["map"], r["collision"], r["knowledge"]), []).append(r)
            lifelong = r.get("on_target", "finish") == "restart"
            if r["label"] == "chs" and r["collision"] != "simultaneous" and not lifelong:
                chs_rows.append((title, r))
        for (m, coll, know), rs in groups.items():
            render = physical_table if coll == "simultaneous" else table
            if all(r.get("on_target", "finish") == "restart" for r in rs):
                render = lifelong_table
            parts += [f"### {m}, collision `{coll}`, knowledge `{know}`", "", render(rs), ""]
        if charts and os.path.isdir(charts):
            for name in sorted(os.listdir(charts)):
                rel = os.path.relpath(os.path.join(charts, name), os.path.dirname(out_path))
                parts.append(f"![{name}]({rel})")
            parts.append("")
    if chs_rows:
        parts += ["## Checks of `chs` against the targets", ""]
        misses = []
        for title, r in chs_rows:
            p = r.get("paper")
            why = []
            if r["sr"] < 0.99:
                # Three decimals: 0.9875 would print as 0.99 and read as no miss.
                why.append(f"SR {r['sr']:.3f} < 0.99")
            if p and r["el"] > p["chs_el"]:
                why.append(f"EL {r['el']:.1f} > paper CHS {p['chs_el']:.1f}")
            if r["conflicts"] > 0:
                why.append(f"{r['conflicts']:.2f} conflicts per episode")
            if why:
                misses.append(f"- {title}: {r['map']} density {r['density']:.2f}, {r['agents']} agents, "
                              f"`{r['label']}` ({r['collision']}): " + "; ".join(why))
        parts += misses if misses else ["Every `chs` cell meets SR >= 0.99, EL <= the paper's CHS and zero conflicts."]
        parts.append("")
        if misses:
            parts += explain(chs_rows, episodes)
        parts += ablations(chs_rows, runs(episodes))
        titles = [t for t, _ in episodes]
        sim = next((t for t in titles if t.startswith("Trains")), None)
        if sim:
            parts += trains(runs(episodes), chs_rows[0][0], sim)
    open(out_path, "w").write("\n".join(parts) + "\n")


CELL = ("map", "density", "agents", "collision", "knowledge")


def same_cell(a, b):
    return all(a[k] == b[k] for k in CELL)


def runs(episodes):
    """Episodes grouped by (section, variant, cell): {key: {seed: episode}}."""
    out = {}
    for t, e in episodes:
        out.setdefault((t, e["label"]) + tuple(e[k] for k in CELL), {})[e["seed"]] = e
    return out


def score(eps):
    """SR and mean EL over a set of episodes."""
    n = max(len(eps), 1)
    return sum(e["csr"] >= 1 for e in eps) / n, sum(e["el"] for e in eps) / n


def ablations(chs_rows, groups):
    """Every `chs` variant of the 40x40 30 % sections beside the default `chs` on the same
    seeds (the default's section has more seeds than an ablation's)."""
    default = {k[2:]: v for k, v in groups.items() if k[1] == "chs" and k[0] == chs_rows[0][0]}
    out = []
    for key, eps in sorted(groups.items(), key=lambda kv: (kv[0][0] != chs_rows[0][0], kv[0])):
        label, cell = key[1], key[2:]
        m, dens, agents = cell[0], cell[1], cell[2]
        if not label.startswith("chs (") or "step limit" in label:
            continue
        if m != "random-40" or dens != 0.3 or agents < 64:
            continue
        base = default.get(cell)
        if not base or not set(eps) <= set(base):
            continue
        sr, el = score(list(eps.values()))
        bsr, bel = score([base[s] for s in eps])
        out.append(f"| {label[5:-1]} | {agents} | {len(eps)} | {sr:.2f} | {el:.1f} | {bsr:.2f} | {bel:.1f} |")
    if not out:
        return []
    return [
        "## Each ablation beside the default on the same instances (40x40, 30 %)",
        "",
        "| variant | agents | instances | SR | EL | default `chs` SR | default `chs` EL |",
        "|---|---|---|---|---|---|---|",
    ] + out + [""]


def explain(chs_rows, episodes):
    """Why the cells that miss a target miss it: the facts this run measured (lower bounds,
    the failed instances, the references on the same instances, a longer step limit), then
    what the failed instances we inspected had in common."""
    groups = runs(episodes)
    out = ["## Why these cells fall short", ""]
    for title, r in chs_rows:
        p = r.get("paper")
        if p and r["el"] > p["chs_el"]:
            line = (
                f"- {title}, density {r['density']:.2f}, {r['agents']} agents: EL {r['el']:.1f} "
                f"against the paper's {p['chs_el']:.1f}. The lower bound on these instances "
                f"(the longest true shortest start-goal distance) is {r['lower_bound']:.1f}"
            )
            if r["el"] <= r["lower_bound"] + 0.05:
                line += ": no method can do better here; the paper's instances are shorter."
            else:
                line += "."
            out.append(line)
        if r["sr"] >= 0.99:
            continue
        cell = tuple(r[k] for k in CELL)
        mine = groups.get((title, r["label"]) + cell, {})
        failed = [(s, e["agents"] - e["goals_reached"]) for s, e in sorted(mine.items()) if e["csr"] < 1]
        seeds = ", ".join(f"{s} ({k} left)" for s, k in failed)
        line = (
            f"- {title}, density {r['density']:.2f}, {r['agents']} agents: SR {r['sr']:.3f}; "
            f"failed instances (seed, agents still out at the step limit): {seeds}."
        )
        others = []
        for key, eps in sorted(groups.items()):
            t, label, c = key[0], key[1], key[2:]
            if c != cell or set(eps) != set(mine) or (t, label) == (title, r["label"]):
                continue
            if label in ("pibt", "lacam") or "step limit" in label:
                sr, el = score(list(eps.values()))
                others.append(f"`{label}` SR {sr:.2f}")
        if others:
            line += " On the same instances: " + ", ".join(others) + "."
        out.append(line)
    out.append("")
    if any(r["sr"] < 0.99 for _, r in chs_rows):
        out += [
            "What the failed instances we inspected (printing the map every step) had in common:",
            "tens of agents crossing between parts of the map through a few narrow passages in",
            "both directions, on maps whose longest shortest path is a large share of the step",
            "limit. The contraflow-aware ranking (`--flow`, on by default) moves the two",
            "directions of a stream into different lanes and round a jammed passage where a",
            "detour exists; where a passage is one cell wide and has no detour it cannot, and",
            "such a jam clears slowly rather than locking for good: the `step limit` figures",
            "above, where this run has them, say how many of the instances finish when an",
            "episode may run longer than the paper's limit, and the `pibt` figures how the",
            "full-information reference fares on the same instances. The next section measures",
            "what each part contributes.",
            "",
        ]
    return out


if __name__ == "__main__":
    main()
