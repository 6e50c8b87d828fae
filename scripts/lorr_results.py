#!/usr/bin/env python3
"""Renders `chs bench --lorr-instance ... --json FILE` summaries as the LoRR tables of
docs/results.md (scripts/reproduce.sh calls it; docs/lorr.md says what is played).

    python3 scripts/lorr_results.py SUMMARY.json [SUMMARY.json ...]
    python3 scripts/lorr_results.py --sums SUMMARY.json [SUMMARY.json ...]

Each file becomes one table, headed by its run command; instances with a best-known count
add a line with the mean ratio to it. `--sums`: one row per file (a variant: its flags),
errands per instance and their sum, and whether the best variant beats the spread of the
plain `--policy chs` runs over seeds.
"""
import json
import sys

HEAD = ("| instance | robots | steps | policy | tick ms | errands | errands/step | best-known "
        "| ratio | late steps | refused steps | p99 ms | max ms | peak MB |")


def row(r):
    best = "-" if r["best_known"] is None else f"{r['best_known']:,}"
    ratio = "-" if r["ratio_to_best"] is None else f"{r['ratio_to_best']:.3f}"
    mb = r["peak_rss_bytes"] / (1 << 20) if r["peak_rss_bytes"] else 0
    return (f"| {r['instance']} | {r['agents']:,} | {r['steps']:,} | {r['policy']} | "
            f"{r['tick_ms']:g} | {r['errands']:,} | {r['errands_per_step']:.3f} | {best} | "
            f"{ratio} | {r['late_steps']} | {r['invalid_steps']} | {r['plan_ms_p99']:.1f} | "
            f"{r['plan_ms_max']:.1f} | {mb:.0f} |")


def arguments(doc):
    """The run's arguments after `chs bench`, each flag with its value; the instance list
    (whose paths may hold spaces, so the recorded command splits them) is one value, the
    file names only."""
    words = doc["command"].split()[2:]
    out, k = [], 0
    while k < len(words):
        w = words[k]
        k += 1
        if w in ("--lorr-instance", "--lorr-output", "--json", "--model"):
            value = []
            while k < len(words) and not words[k].startswith("--"):
                value.append(words[k])
                k += 1
            value = " ".join(value)
            if w == "--lorr-instance":
                value = ",".join(p.rsplit("/", 1)[-1] for p in value.split(","))
            else:
                value = value.rsplit("/", 1)[-1]
            out.append((w, value))
        elif k < len(words) and not words[k].startswith("--"):
            out.append((w, words[k]))
            k += 1
        else:
            out.append((w, None))
    return out


def command(doc):
    return "chs bench " + " ".join(w if v is None else f"{w} {v}" for w, v in arguments(doc))


SKIP = {"--model", "--json", "--lorr-instance", "--max-steps", "--lorr-output"}


def variant(doc):
    return " ".join(w if v is None else f"{w} {v}" for w, v in arguments(doc) if w not in SKIP)


def sums(paths):
    """One row per run; then each variant's runs over seeds against the defaults' range.
    Prints, last, the flags of the variants whose every seed beat the defaults' best run
    (on a line starting `chosen:`), for the caller to run on the Main Round."""
    docs = [json.load(open(p)) for p in paths]
    names = [r["instance"].replace("EI23-", "") for r in docs[0]["lorr"]]
    head = "| variant | " + " | ".join(names) + " | sum |"
    print()
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    groups = {}
    for doc in docs:
        counts = [r["errands"] for r in doc["lorr"]]
        v = variant(doc)
        print(f"| `{v}` | " + " | ".join(f"{c:,}" for c in counts) + f" | {sum(counts):,} |")
        flags = [(w, x) for w, x in arguments(doc) if w not in SKIP and w != "--first-seed"]
        key = " ".join(w if x is None else f"{w} {x}" for w, x in flags)
        groups.setdefault(key, []).append(sum(counts))
    base = groups.pop("--policy chs", [])
    if not base:
        return
    lo, hi = min(base), max(base)
    print()
    print(f"The defaults (`--policy chs`) over {len(base)} seeds: {lo:,} to {hi:,} errands in all.")
    chosen = []
    for key, runs in groups.items():
        better = min(runs) > hi
        if better and len(runs) == len(base):
            chosen.append(key)
        word = "above" if better else "not above"
        print(f"`{key}` over {len(runs)} seed{'s' if len(runs) > 1 else ''}: "
              f"{min(runs):,} to {max(runs):,}, {word} the defaults' range.")
    print()
    print("chosen: " + ("; ".join(chosen) if chosen else "none"))


def main():
    if sys.argv[1:2] == ["--sums"]:
        sums(sys.argv[2:])
        return
    for path in sys.argv[1:]:
        doc = json.load(open(path))
        rows = doc["lorr"]
        print()
        print(f"`{command(doc)}`")
        print()
        print(HEAD)
        print("|" + "---|" * (HEAD.count("|") - 1))
        for r in rows:
            print(row(r))
        ratios = [r["ratio_to_best"] for r in rows if r["ratio_to_best"] is not None]
        if ratios:
            print()
            print(f"Mean ratio to best-known over {len(ratios)} instances: "
                  f"{sum(ratios) / len(ratios):.3f}.")


if __name__ == "__main__":
    main()
