"""Print docs/RESULTS.md's detector tables from a folder of grasp-eval / grasp-segeval reports.

    python tools/results_tables.py reports

Reads SPLIT_METHOD.json (grasp-eval) and segmenter_SPLIT.json / plane-dbscan_SPLIT.json
(grasp-segeval), as tools/reproduce_results.sh names them, and prints markdown: the AP table
(Tables I/III analogue), the scale table (Tables II/IV analogue, with each method's share of
grasps per width class), paired per-frame differences and the segmenters' table. Methods or
splits without a report are left out.
"""

from __future__ import annotations

import argparse
import json
import math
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
}
PAIRS = (  # (a, b): a - b per frame
    ("erf-cpu", "gsnet-cpu"),
    ("erf-cpu", "erf-no-pa-cpu"),
    ("erf-cpu", "erf-no-mrcg-cpu"),
    ("erf-no-pa-cpu", "gsnet-cpu"),
    ("erf-no-mrcg-cpu", "gsnet-cpu"),
    ("erf-cpu-gbs", "erf-cpu"),
    ("erf-cpu-gbs-gt", "erf-cpu"),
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


def scale_table(folder: Path) -> list[str]:
    lines = ["| method | split | AP_S | AP_M | AP_L | mean | grasps < 4 cm | 4-7 cm | >= 7 cm |",
             "|---|---|---|---|---|---|---|---|---|"]
    for key, label in METHODS.items():
        for split in SPLITS:
            r = load(folder, f"{split}_{key}")
            if r is None:
                continue
            aps = [r["scale"][s]["AP"] for s in SCALES]
            shares = [r["scale"][s].get("grasp_share", math.nan) for s in SCALES]
            ap_cells = " | ".join(f"{v:.2f}" for v in aps)
            share_cells = " | ".join(f"{100 * v:.0f} %" for v in shares)
            lines.append(f"| {label} | {split} | {ap_cells} | {sum(aps) / 3:.2f} | {share_cells} |")
    return lines


def paired_table(folder: Path) -> list[str]:
    lines = ["| comparison | split | mean AP difference | SE | frames better / worse / of |",
             "|---|---|---|---|---|"]
    for a, b in PAIRS:
        for split in SPLITS:
            ra, rb = load(folder, f"{split}_{a}"), load(folder, f"{split}_{b}")
            if ra is None or rb is None:
                continue
            diffs = [x - y for x, y in zip(ra["frame_AP"], rb["frame_AP"], strict=True)]
            n = len(diffs)
            mean = sum(diffs) / n
            se = math.sqrt(sum((d - mean) ** 2 for d in diffs) / (n - 1) / n) if n > 1 else math.nan
            better, worse = sum(d > 1e-9 for d in diffs), sum(d < -1e-9 for d in diffs)
            lines.append(f"| {a} - {b} | {split} | {mean:+.2f} | {se:.2f} | "
                         f"{better} / {worse} / {n} |")
    return lines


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
    folder = parser.parse_args().folder
    for title, table in (("AP", ap_table), ("AP by grasp width", scale_table),
                         ("paired per-frame AP differences", paired_table), ("segmenters", segmenter_table)):
        print(f"### {title}\n")
        print("\n".join(table(folder)) + "\n")


if __name__ == "__main__":
    main()
