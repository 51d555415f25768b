"""The sparse conv's compute layouts against each other, layer by layer, on a real detection.

    python bench/bench_conv_layouts.py [--checkpoint CKPT] [--data DIR] [--repeats 7] [--threads 2]
                                       [--detections 20]

Records every kernel-map conv of one detection of the shipped erf-cpu on frame 0 of a graspd
dataset (bench_detector's frame), then times each layer's forward (no grad) in each layout,
one after the other, median of the repeats:
- per offset (models/sparse_conv.py kernel_map_conv): one gather of all pairs, a matmul per
  kernel offset into one buffer, one index_add_;
- im2col (models/sparse_conv.py im2col_conv): a (sites, K^3 * Cin) gather with a zero row
  for empty offsets and one matmul;
- chosen: what graspd runs (apply_kernel_map picks one of the two per layer);
- padded bmm, tried: every offset's pairs padded to the largest count, one gather, one bmm,
  one index_add_;
- fused, tried: gather, matmul and index_add_ per offset through reused (cache-sized) buffers.
Prints each layer (kernel, channels, output sites, the share of the K^3 offsets that hold a
site), the times, the largest difference from the per-offset output, the totals, and the
achieved GFLOP/s of the chosen layouts against a plain 1024^3 matmul (docs/RESULTS.md
"Sixth pass"). The tried layouts live here only. Then whole detections in one process,
alternating per offset everywhere (the layout before im2col existed) with the chosen
layouts: the medians of the total and the backbone, and how far the grasps moved.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

import graspd.models.sparse_conv as sparse_conv
from graspd.models.detector import DetectOptions, GraspDetector
from graspd.models.process_settings import configure_process
from graspd.models.sparse_conv import KernelMap, MapCache

sys.path.insert(0, str(Path(__file__).parent))
from bench_detector import frame_points  # noqa: E402 - the same frame as the detector's bench


def record_convs(detector: GraspDetector, points) -> list[tuple[Tensor, Tensor, KernelMap]]:
    """(feats, weight, kernel map) of every apply_kernel_map call of one detection."""
    calls: list[tuple[Tensor, Tensor, KernelMap]] = []
    original = sparse_conv.apply_kernel_map

    def recording(feats: Tensor, weight: Tensor, kmap: KernelMap, maps: MapCache) -> Tensor:
        calls.append((feats.detach(), weight.detach(), kmap))
        return original(feats, weight, kmap, maps)

    sparse_conv.apply_kernel_map = recording
    try:
        with torch.no_grad():
            detector.detect(points, DetectOptions())
    finally:
        sparse_conv.apply_kernel_map = original
    return calls


def im2col(feats: Tensor, weight: Tensor, kmap: KernelMap) -> Callable[[], Tensor]:
    index = MapCache().im2col_index(kmap, weight.shape[0], len(feats))
    return lambda: sparse_conv.im2col_conv(feats, weight, index)


def chosen(feats: Tensor, weight: Tensor, kmap: KernelMap) -> Callable[[], Tensor]:
    maps = MapCache()
    return lambda: sparse_conv.apply_kernel_map(feats, weight, kmap, maps)


def padded_bmm(feats: Tensor, weight: Tensor, kmap: KernelMap) -> Callable[[], Tensor]:
    cin, cout = weight.shape[1:]
    longest = max(kmap.counts)
    gather = torch.full((len(kmap.offsets), longest), len(feats), dtype=torch.int64)
    scatter = torch.full((len(kmap.offsets), longest), kmap.num_out, dtype=torch.int64)
    for row, (_, rows) in enumerate(sparse_conv._segments(kmap)):
        gather[row, :rows.stop - rows.start] = kmap.in_idx[rows]
        scatter[row, :rows.stop - rows.start] = kmap.out_idx[rows]
    weights = weight.index_select(0, torch.tensor(kmap.offsets))

    def run() -> Tensor:
        padded = torch.cat([feats, feats.new_zeros(1, cin)])
        products = torch.bmm(padded.index_select(0, gather.view(-1)).view(*gather.shape, cin), weights)
        out = feats.new_zeros((kmap.num_out + 1, cout))  # the last row takes the padding
        if kmap.identity is not None:
            out[:-1] = feats.mm(weight[kmap.identity])
        return out.index_add_(0, scatter.view(-1), products.view(-1, cout))[:-1]

    return run


def fused(feats: Tensor, weight: Tensor, kmap: KernelMap) -> Callable[[], Tensor]:
    cin, cout = weight.shape[1:]
    gathered, products = feats.new_empty((max(kmap.counts), cin)), feats.new_empty((max(kmap.counts), cout))

    def run() -> Tensor:
        out = (feats.mm(weight[kmap.identity]) if kmap.identity is not None
               else feats.new_zeros((kmap.num_out, cout)))
        for k, rows in sparse_conv._segments(kmap):
            n = rows.stop - rows.start
            torch.index_select(feats, 0, kmap.in_idx[rows], out=gathered[:n])
            torch.mm(gathered[:n], weight[k], out=products[:n])
            out.index_add_(0, kmap.out_idx[rows], products[:n])
        return out

    return run


LAYOUTS = {"im2col": im2col, "chosen": chosen, "padded bmm": padded_bmm, "fused": fused}


@contextlib.contextmanager
def per_offset_only():
    saved = sparse_conv.IM2COL_MAX_ELEMENTS
    sparse_conv.IM2COL_MAX_ELEMENTS = -1
    try:
        yield
    finally:
        sparse_conv.IM2COL_MAX_ELEMENTS = saved


def detection_ab(detector: GraspDetector, points: np.ndarray, runs: int) -> None:
    """Alternating detections, per offset only against the chosen layouts, same seeds."""
    layouts = {"per offset": per_offset_only, "chosen": contextlib.nullcontext}
    times: dict[str, dict[str, list[float]]] = {name: {"total": [], "backbone": []} for name in layouts}
    grasps: dict[str, np.ndarray] = {}
    options = DetectOptions(max_grasps=100)
    for run in range(runs + 1):  # round 0 warms both up
        for name in list(layouts)[::1 if run % 2 else -1]:
            with layouts[name]():
                result = detector.detect(points, dataclasses.replace(options, seed=run))
            grasps[name] = result.grasps.array
            if run:
                times[name]["total"].append(sum(result.timings_ms.values()))
                times[name]["backbone"].append(result.timings_ms["backbone"])
    medians = {name: {k: statistics.median(v) for k, v in t.items()} for name, t in times.items()}
    for name, m in medians.items():
        print(f"detection, {name:10s}: total {m['total']:.1f} ms, backbone {m['backbone']:.1f} ms "
              f"(median of {runs})")
    print(f"chosen / per offset: total {medians['chosen']['total'] / medians['per offset']['total']:.3f}, "
          f"backbone {medians['chosen']['backbone'] / medians['per offset']['backbone']:.3f}")
    a, b = grasps["per offset"], grasps["chosen"]
    if a.shape != b.shape:
        print(f"grasps of the last seed: {len(a)} per offset against {len(b)} chosen")
    else:
        print(f"grasps of the last seed: {len(a)}, {int((a == b).all(1).sum())} identical; largest change "
              f"{float(np.abs(a - b).max()):.2e} (score, width, pose: graspnetAPI rows)")


def median_ms(fn: Callable[[], Tensor], repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", type=Path, default=Path("models/checkpoints/erf-cpu.pt"))
    parser.add_argument("--data", type=Path, default=Path("data/seen"))
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--detections", type=int, default=20, help="alternating pairs of whole detections")
    args = parser.parse_args()
    configure_process()
    torch.set_num_threads(args.threads)
    detector, points = GraspDetector.from_checkpoint(args.checkpoint), frame_points(args.data)
    calls = [c for c in record_convs(detector, points) if c[1].shape[0] > 1]  # 1x1: one matmul in any layout
    totals = dict.fromkeys(["per offset", *LAYOUTS], 0.0)
    flops = 0.0
    print(f"{'layer':24s} {'fill':>5s} " + " ".join(f"{name:>11s}" for name in totals) + "  max |diff|")
    with torch.no_grad():
        for feats, weight, kmap in calls:
            num_offsets, cin, cout = weight.shape
            pairs = len(kmap.in_idx) + (kmap.num_out if kmap.identity is not None else 0)
            reference = sparse_conv.kernel_map_conv(feats, weight, kmap)
            runs = {"per offset": lambda f=feats, w=weight, m=kmap: sparse_conv.kernel_map_conv(f, w, m)}
            runs |= {name: make(feats, weight, kmap) for name, make in LAYOUTS.items()}
            times = {name: median_ms(fn, args.repeats) for name, fn in runs.items()}
            diff = max(float((fn() - reference).abs().max()) for fn in runs.values())
            for name, ms in times.items():
                totals[name] += ms
            flops += 2.0 * pairs * cin * cout
            label = f"K={num_offsets} {cin}->{cout} x{kmap.num_out}"
            print(f"{label:24s} {pairs / (kmap.num_out * num_offsets):5.2f} "
                  + " ".join(f"{times[name]:8.2f} ms" for name in totals) + f"  {diff:.1e}")
    print(f"{'total':24s} {'':5s} " + " ".join(f"{ms:8.1f} ms" for ms in totals.values()))
    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    plain = 2 * 1024**3 / (median_ms(lambda: a.mm(b), args.repeats) / 1e3)
    for name in ("per offset", "chosen"):
        achieved = flops / (totals[name] / 1e3)
        print(f"{name}: {achieved / 1e9:.1f} GFLOP/s of the pairs' FLOPs, {achieved / plain:.0%} of a plain "
              f"1024^3 matmul's {plain / 1e9:.1f} GFLOP/s")
    if args.detections:
        detection_ab(detector, points, args.detections)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
