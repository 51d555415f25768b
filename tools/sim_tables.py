"""The RESULTS tables of the pybullet benchmark from grasp-sim reports.

    python tools/sim_tables.py reports/sim         # REPORTS/PLANNER-SCENES/report.json, as run
    python tools/sim_tables.py docs/results/sim    # PLANNER-SCENES.json, the committed copies
    python tools/sim_tables.py reports/sim --against docs/results/sim/budget-4160   # other weights

Prints, per scene kind: the planners' SR / completion / outcomes table, paired differences
by scene (erf-cpu - gsnet-cpu, erf-cpu+GBS - erf-cpu), the objects left on the table, and the
seconds per attempt by stage with each run's wall time. ``--against OLD`` adds, per run that
both folders hold, the paired differences this run - OLD's (other weights, the same scenes).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from graspd.sim_client.clutter_removal import SCENE_KINDS
from graspd.sim_client.sim_metrics import markdown_table, paired_by_scene

PAIRS = (("erf-cpu", "gsnet-cpu"), ("erf-cpu+GBS", "erf-cpu"), ("oracle", "erf-cpu"))
STAGES = ("render", "detect", "check", "physics")


def load(folder: Path) -> dict[tuple[str, str], dict]:
    reports = {}
    for path in sorted(folder.glob("*/report.json")) + sorted(folder.glob("*.json")):  # runs or copies
        report = json.loads(path.read_text())
        reports[(report["planner"], report["scenes"])] = report
    return reports


def _fmt(stat: dict) -> str:
    if stat["mean"] is None:
        return "-"
    se = f" (SE {stat['se']:.3f})" if stat["se"] is not None else ""
    return f"{stat['mean']:+.3f}{se}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("reports", type=Path)
    parser.add_argument("--against", type=Path, default=None,
                        help="reports of the same runs with other weights: paired differences")
    args = parser.parse_args(argv)
    reports = load(args.reports)
    old = load(args.against) if args.against is not None else {}
    if args.against is not None and not old:
        print(f"no reports under --against {args.against}", file=sys.stderr)
        return 2
    if not reports:
        print(f"no */report.json under {args.reports}", file=sys.stderr)
        return 2
    for kind in SCENE_KINDS:
        runs = {planner: r for (planner, scenes), r in reports.items() if scenes == kind}
        if not runs:
            continue
        seeds = sorted({(r["first_seed"], len(r["rounds"])) for r in runs.values()})
        print(f"## {kind} scenes (first seed, rounds: {seeds})\n")
        print(markdown_table([(p, r["summary"]) for p, r in runs.items()]))
        print("| paired by scene | scenes | completion a - b | SR a - b | scenes a better / tie / worse |")
        print("|---|---|---|---|---|")
        pairs = [(f"{a} - {b}", runs[a], runs[b]) for a, b in PAIRS if a in runs and b in runs]
        pairs += [(f"{p} - {p} ({args.against})", r, old[(p, kind)])
                  for p, r in runs.items() if (p, kind) in old]
        for name, a, b in pairs:
            d = paired_by_scene(a["rounds"], b["rounds"])
            record = " / ".join(str(n) for n in d["wins_ties_losses"])
            print(f"| {name} | {d['scenes']} | {_fmt(d['completion'])} | {_fmt(d['sr'])} | {record} |")
        print("\n| planner | objects left on the table (rounds) | collisions: what the hand hit |")
        print("|---|---|---|")
        for planner, r in runs.items():
            left = Counter(o for rd in r["rounds"] for o in sorted(set(rd["placed"]) - set(rd["removed"])))
            hit = Counter(t for rd in r["rounds"] for a in rd["attempts"] if a["outcome"] == "collision"
                          for t in a["touched"] or ["nothing"])
            print(f"| {planner} | {', '.join(f'{k} {v}' for k, v in left.most_common()) or '-'} | "
                  f"{', '.join(f'{k} {v}' for k, v in hit.most_common()) or '-'} |")
        print()
    print("## Seconds per attempt (median over executed attempts; detect = the gRPC call) and wall time\n")
    print("| run | attempts | " + " | ".join(STAGES) + " | total | wall (s) |")
    print("|---|---|" + "---|" * (len(STAGES) + 2))
    for (planner, kind), r in reports.items():
        done = [a for rd in r["rounds"] for a in rd["attempts"] if a["grasp"] is not None]
        med = [float(np.median([a["seconds"][s] for a in done])) for s in STAGES]
        total = float(np.median([sum(a["seconds"].values()) for a in done]))
        print(f"| {planner} {kind} | {len(done)} | " + " | ".join(f"{m:.2f}" for m in med)
              + f" | {total:.2f} | {r['wall_seconds']:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
