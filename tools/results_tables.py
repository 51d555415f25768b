"""Print docs/RESULTS.md's detector tables from a folder of grasp-eval / grasp-segeval reports.

    python tools/results_tables.py reports [--against reports/collision-0.01]
    python tools/results_tables.py reports/train-240/val --best erf-cpu   # the step to keep

Reads SPLIT_METHOD.json (grasp-eval) and segmenter_SPLIT.json / plane-dbscan_SPLIT.json
(grasp-segeval), as tools/reproduce_results.sh names them, and prints markdown: the AP table
(Tables I/III analogue), the scale table (Tables II/IV analogue, with each method's share of
grasps per width class), paired per-frame differences, the outcomes of the evaluated grasps
(collision, empty, no force closure, force closure), AP against training steps (reports named
SPLIT_CONFIG-stepNNNN.json) and the segmenters' table. Methods, splits and tables without a
report are left out. --against OTHER adds each method's paired difference to its report of the
same name in OTHER (the same weights scored another way, e.g. another collision threshold).
--best CONFIG prints only the step of CONFIG's snapshot reports with the highest AP (the
earliest of equals): how a run is chosen on a validation split.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
from collections.abc import Iterator
from pathlib import Path

SPLITS = ("seen", "similar", "novel")
SCALES = ("small", "medium", "large")
METHODS = {  # report suffix -> row label
    "oracle": "oracle (label grasps)",
    "random": "random",
    "gsnet-cpu": "gsnet-cpu",
    "erf-no-pa-cpu": "erf-no-pa-cpu (MrCG, no PA)",
    "erf-no-mrcg-cpu": "erf-no-mrcg-cpu (PA, one radius)",
    "erf-cpu": "erf-cpu (MrCG + PA)",
    "erf-cpu-gbs": "erf-cpu + GBS (learned segmenter)",
    "erf-cpu-gbs-gt": "erf-cpu + GBS (true masks, diagnostic)",
    "erf-cpu-plain": "erf-cpu continued, plain loss",  # tools/reproduce_results.sh balance-240
    "erf-cpu-balanced": "erf-cpu continued, scale-balanced loss",
    "erf-cpu-balanced-gbs": "erf-cpu continued, scale-balanced loss, + GBS (learned segmenter)",
    "gsnet-cpu-balanced": "gsnet-cpu continued, scale-balanced loss",
    "erf-cpu-prior": "erf-cpu continued, scale-balanced by the data's class counts",  # prior-256
    "erf-cpu-prior-gbs": "erf-cpu continued, scale-balanced by the data's class counts, + GBS",
    "gsnet-cpu-prior": "gsnet-cpu continued, scale-balanced by the data's class counts",
}
PAIRS = (  # (a, b): a - b per frame
    ("erf-cpu", "gsnet-cpu"),
    ("erf-cpu", "erf-no-pa-cpu"),
    ("erf-cpu", "erf-no-mrcg-cpu"),
    ("erf-no-pa-cpu", "gsnet-cpu"),
    ("erf-no-mrcg-cpu", "gsnet-cpu"),
    ("erf-cpu-gbs", "erf-cpu"),
    ("erf-cpu-gbs-gt", "erf-cpu"),
    ("erf-cpu-plain", "erf-cpu"),
    ("erf-cpu-balanced", "erf-cpu"),
    ("erf-cpu-balanced", "erf-cpu-plain"),
    ("erf-cpu-balanced-gbs", "erf-cpu-balanced"),
    ("erf-cpu-balanced", "gsnet-cpu-balanced"),
    ("gsnet-cpu-balanced", "gsnet-cpu"),
    ("erf-cpu-prior", "erf-cpu-balanced"),
    ("gsnet-cpu-prior", "gsnet-cpu-balanced"),
    ("erf-cpu-prior", "gsnet-cpu-prior"),
    ("erf-cpu-prior-gbs", "erf-cpu-prior"),
)
SEGMENTERS = {"segmenter": "learned segmenter (segmenter-cpu)", "plane-dbscan": "plane + DBSCAN fallback"}
SEGMENT_COLUMNS = ("overlap_precision", "overlap_recall", "overlap_f", "mean_iou", "objects_075")


def load(folder: Path, name: str) -> dict | None:
    path = folder / f"{name}.json"
    return json.loads(path.read_text()) if path.is_file() else None


def ap_table(folder: Path) -> list[str]:
    lines = ["| method | " + " | ".join(f"{s} AP | AP0.8 | AP0.4" for s in SPLITS) + " |",
             "|---|" + "---|" * (3 * len(SPLITS))]
    for key, label in METHODS.items():
        reports = [load(folder, f"{s}_{key}") for s in SPLITS]
        if any(r is None for r in reports):
            continue
        cells = [f"{r[c]:.2f}" for r in reports for c in ("AP", "AP0.8", "AP0.4")]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


def method_reports(folder: Path) -> Iterator[tuple[str, str, str, dict]]:
    """(report suffix, row label, split, report) of every method and split with a report, in
    table order."""
    for key, label in METHODS.items():
        for split in SPLITS:
            r = load(folder, f"{split}_{key}")
            if r is not None:
                yield key, label, split, r


def scale_table(folder: Path) -> list[str]:
    lines = ["| method | split | AP_S | AP_M | AP_L | mean | grasps < 4 cm | 4-7 cm | >= 7 cm |",
             "|---|---|---|---|---|---|---|---|---|"]
    for _, label, split, r in method_reports(folder):
        aps = [r["scale"][s]["AP"] for s in SCALES]
        shares = [r["scale"][s].get("grasp_share", math.nan) for s in SCALES]
        ap_cells = " | ".join(f"{v:.2f}" for v in aps)
        share_cells = " | ".join(f"{100 * v:.0f} %" for v in shares)
        lines.append(f"| {label} | {split} | {ap_cells} | {sum(aps) / 3:.2f} | {share_cells} |")
    return lines


def frame_aps(report: dict, metric: str = "AP") -> list[float]:
    """Per-frame AP, or per-frame AP_S ("AP_S") of the scale-balanced protocol."""
    return report["frame_AP"] if metric == "AP" else report["scale"]["small"]["frame_AP"]


def paired_cells(ra: dict, rb: dict, metric: str = "AP") -> str:
    """'mean | SE | better / worse / of' of the per-frame differences ra - rb (same frames)."""
    diffs = [x - y for x, y in zip(frame_aps(ra, metric), frame_aps(rb, metric), strict=True)]
    n = len(diffs)
    mean = sum(diffs) / n
    se = math.sqrt(sum((d - mean) ** 2 for d in diffs) / (n - 1) / n) if n > 1 else math.nan
    better, worse = sum(d > 1e-9 for d in diffs), sum(d < -1e-9 for d in diffs)
    return f"{mean:+.2f} | {se:.2f} | {better} / {worse} / {n}"


def paired_table(folder: Path) -> list[str]:
    lines = ["| comparison | metric | split | mean difference | SE | frames better / worse / of |",
             "|---|---|---|---|---|---|"]
    for (a, b), metric, split in itertools.product(PAIRS, ("AP", "AP_S"), SPLITS):
        ra, rb = load(folder, f"{split}_{a}"), load(folder, f"{split}_{b}")
        if ra is not None and rb is not None:
            lines.append(f"| {a} - {b} | {metric} | {split} | {paired_cells(ra, rb, metric)} |")
    return lines


def against_table(folder: Path, other: Path) -> list[str]:
    """Each method's report here against its namesake in ``other``: AP, AP_S, paired AP and AP_S."""
    lines = ["| method | split | AP | AP there | AP_S | AP_S there | mean AP difference | SE | "
             "frames better / worse / of | mean AP_S difference | SE | frames better / worse / of |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for key, label, split, r in method_reports(folder):
        there = load(other, f"{split}_{key}")
        if there is not None:
            lines.append(f"| {label} | {split} | {r['AP']:.2f} | {there['AP']:.2f} | "
                         f"{r['scale']['small']['AP']:.2f} | {there['scale']['small']['AP']:.2f} | "
                         f"{paired_cells(r, there)} | {paired_cells(r, there, 'AP_S')} |")
    return lines


def outcome_table(folder: Path) -> list[str]:
    """What became of the evaluated grasps: where the AP is lost."""
    lines = ["| method | split | grasps / frame | collision | empty | no force closure | force closure |",
             "|---|---|---|---|---|---|---|"]
    for _, label, split, r in method_reports(folder):
        if "outcomes" in r:  # reports written before the evaluator counted them have none
            o = r["outcomes"]
            shares = " | ".join(f"{100 * o[k]:.0f} %" for k in ("collision", "empty", "no_force_closure",
                                                                 "force_closure"))
            lines.append(f"| {label} | {split} | {o['grasps']:.1f} | {shares} |")
    return lines


def steps_table(folder: Path) -> list[str]:
    """AP against training steps, from SPLIT_CONFIG-stepNNNN.json snapshots' reports."""
    lines = ["| config | steps | " + " | ".join(f"{s} AP" for s in SPLITS) + " |",
             "|---|---|" + "---|" * len(SPLITS)]
    runs = sorted({p.stem.split("_", 1)[1] for p in folder.glob("*_*-step*.json")},
                  key=lambda name: (name.rsplit("-step", 1)[0], int(name.rsplit("-step", 1)[1])))
    for run in runs:
        config, step = run.rsplit("-step", 1)
        cells = [load(folder, f"{s}_{run}") for s in SPLITS]
        lines.append(f"| {config} | {int(step)} | "
                     + " | ".join("-" if r is None else f"{r['AP']:.2f}" for r in cells) + " |")
    return lines


def snapshot_aps(folder: Path, config: str) -> list[tuple[int, float]]:
    """(step, AP) of ``config``'s SPLIT_CONFIG-stepNNNN.json reports in folder, by step."""
    return sorted((int(p.stem.rsplit("-step", 1)[1]), json.loads(p.read_text())["AP"])
                  for p in folder.glob(f"*_{config}-step*.json"))


def best_step(folder: Path, config: str) -> int:
    """The step of ``config``'s SPLIT_CONFIG-stepNNNN.json report with the highest AP."""
    scored = snapshot_aps(folder, config)
    if not scored:
        raise SystemExit(f"results_tables.py: no {config} snapshot reports in {folder}")
    return max(scored, key=lambda item: (item[1], -item[0]))[0]


def segmenter_table(folder: Path) -> list[str]:
    lines = ["| segmenter | split | " + " | ".join(SEGMENT_COLUMNS) + " | s/frame |",
             "|---|---|" + "---|" * (len(SEGMENT_COLUMNS) + 1)]
    for key, label in SEGMENTERS.items():
        for split in SPLITS:
            r = load(folder, f"{key}_{split}")
            if r is not None:
                lines.append(f"| {label} | {split} | " + " | ".join(f"{r[c]:.3f}" for c in SEGMENT_COLUMNS)
                             + f" | {r['seconds_per_frame_median']:.2f} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("--against", type=Path, help="a folder of the same reports scored another way")
    parser.add_argument("--best", metavar="CONFIG", help="print the step of CONFIG's best snapshot")
    args = parser.parse_args()
    for path in (args.folder, args.against):
        if path is not None and not path.is_dir():
            parser.error(f"{path} is not a folder of reports")
    if args.best:
        print(best_step(args.folder, args.best))
        return
    folder = args.folder
    tables = [("AP", ap_table), ("AP by grasp width", scale_table),
              ("paired per-frame AP differences", paired_table),
              ("outcomes of the evaluated grasps", outcome_table),
              ("AP against training steps", steps_table), ("segmenters", segmenter_table)]
    if args.against:
        tables.append((f"against {args.against}", lambda f: against_table(f, args.against)))
    for title, table in tables:
        rows = table(folder)
        if len(rows) > 2:  # a header alone: no report of that kind in the folder
            print(f"### {title}\n")
            print("\n".join(rows) + "\n")


if __name__ == "__main__":
    main()
