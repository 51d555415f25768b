"""Training-loss curves of grasp-train runs as one SVG: a panel per loss term, a line per run.

    python tools/plot_curves.py runs/erf-cpu runs/gsnet-cpu ... --out docs/results/loss_curves.svg
        [--val reports/train-240/val]

Reads each run's curves.csv (a resumed run repeats the steps it redid: the last row of a
step wins), smooths with a centred moving average, and draws log-scale axes. --val adds a
panel of validation AP (linear axis) from grasp-eval reports SPLIT_CONFIG-stepNNNNNN.json,
CONFIG being the longest config name that starts the run's folder name, with or without its
budget tag (runs/erf-cpu-b240-plain: erf-cpu-plain, or erf-cpu). Written as
plain SVG because no plotting library is among graspd's dependencies.
"""

from __future__ import annotations

import argparse
import csv
import math
import re
from pathlib import Path

import numpy as np
from results_tables import snapshot_aps  # tools/, beside this script

COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b")
NON_LOSS = ("step", "epoch", "lr", "seconds")
PANEL_W, PANEL_H, MARGIN = 300, 190, 44


def read_curves(run: Path) -> dict[str, np.ndarray]:
    rows: dict[int, dict[str, str]] = {}
    with open(run / "curves.csv", newline="") as f:
        for row in csv.DictReader(f):
            rows[int(row["step"])] = row
    steps = sorted(rows)
    return {key: np.array([float(rows[s][key]) for s in steps]) for key in rows[steps[0]]}


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    if len(values) < window:
        return values
    kernel = np.ones(window) / window
    padded = np.pad(values, (window // 2, window - 1 - window // 2), mode="edge")
    return np.convolve(padded, kernel, mode="valid")


def read_val_ap(folder: Path, run: str) -> tuple[np.ndarray, np.ndarray]:
    """(steps, AP) of the run's snapshot reports in folder (empty when it has none)."""
    configs = {p.stem.split("_", 1)[1].rsplit("-step", 1)[0] for p in folder.glob("*_*-step*.json")}
    untagged = re.sub(r"-[a-z]?\d+(?=-|$)", "", run)  # erf-cpu-b240-plain -> erf-cpu-plain
    matching = [c for c in configs if run.startswith(c) or untagged.startswith(c)]
    if not matching:
        return np.zeros(0), np.zeros(0)
    scored = snapshot_aps(folder, max(matching, key=len))
    return np.array([s for s, _ in scored], dtype=float), np.array([ap for _, ap in scored])


def panel(x0: float, y0: float, title: str, series: list[tuple[str, np.ndarray, np.ndarray]],
          log: bool = True) -> list[str]:
    series = [item for item in series if len(item[1])]
    max_step = max(s.max() for _, s, _ in series) or 1.0
    scale = np.log10 if log else (lambda v: v)
    values = np.concatenate([v[v > 0] if log else v for _, _, v in series])
    lo, hi = float(scale(values.min())), float(scale(values.max()))
    hi = hi if hi > lo else lo + 1
    w, h = PANEL_W - MARGIN - 8, PANEL_H - MARGIN
    out = [f'<g transform="translate({x0},{y0})">',
           f'<text x="{MARGIN + w / 2}" y="12" text-anchor="middle" font-size="12">{title}</text>',
           f'<rect x="{MARGIN}" y="18" width="{w}" height="{h - 18}" fill="none" stroke="#999"/>']
    for frac in (0.0, 0.5, 1.0):
        value = 10 ** (lo + frac * (hi - lo)) if log else lo + frac * (hi - lo)
        y = 18 + (1 - frac) * (h - 18)
        out.append(f'<text x="{MARGIN - 3}" y="{y + 4:.1f}" text-anchor="end" font-size="9">'
                   f'{value:.3g}</text>')
    out.append(f'<text x="{MARGIN + w}" y="{h + 12}" text-anchor="end" font-size="9">'
               f'step {int(max_step)}</text>')
    for colour, (_, steps, values) in zip(COLOURS, series, strict=False):
        keep = values > 0 if log else np.ones(len(values), dtype=bool)
        xs = MARGIN + steps[keep] / max_step * w
        ys = 18 + (1 - (scale(values[keep]) - lo) / (hi - lo)) * (h - 18)
        points = " ".join(f"{x:.1f},{y:.1f}" for x, y in zip(xs, ys, strict=True))
        out.append(f'<polyline points="{points}" fill="none" stroke="{colour}" stroke-width="1.2"/>')
    out.append("</g>")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--window", type=int, default=25, help="moving-average steps")
    parser.add_argument("--val", type=Path, help="folder of the runs' snapshot reports on a validation split")
    args = parser.parse_args()
    curves = {run.name: read_curves(run) for run in args.runs}
    terms = [k for k in next(iter(curves.values())) if k not in NON_LOSS]
    val = {name: read_val_ap(args.val, name) for name in curves} if args.val else {}
    cols = 3
    rows = math.ceil((len(terms) + bool(val)) / cols)
    width, height = cols * PANEL_W, rows * PANEL_H + 30
    svg = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
           'font-family="sans-serif">',
           f'<rect width="{width}" height="{height}" fill="white"/>']
    for i, term in enumerate(terms):
        series = [(name, c["step"], smooth(c[term], args.window)) for name, c in curves.items()]
        svg += panel((i % cols) * PANEL_W, (i // cols) * PANEL_H, f"{term} loss", series)
    if val:
        i = len(terms)
        svg += panel((i % cols) * PANEL_W, (i // cols) * PANEL_H, f"AP on {args.val}",
                     [(name, *val[name]) for name in curves], log=False)
    for i, name in enumerate(curves):
        x = 10 + i * (width - 20) / len(curves)
        colour = COLOURS[i % len(COLOURS)]
        svg.append(f'<rect x="{x:.0f}" y="{height - 20}" width="14" height="4" fill="{colour}"/>')
        svg.append(f'<text x="{x + 18:.0f}" y="{height - 14}" font-size="11">{name}</text>')
    svg.append("</svg>")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(svg))
    for name, c in curves.items():
        first, last = c["total"][:25].mean(), c["total"][-25:].mean()
        print(f"{name}: {int(c['step'][-1])} steps, total loss {first:.3f} (first 25) -> "
              f"{last:.3f} (last 25)")
    for name, (steps, ap) in val.items():
        points = ", ".join(f"{a:.2f} (step {int(s)})" for s, a in zip(steps, ap, strict=True))
        print(f"{name}: validation AP {points}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
