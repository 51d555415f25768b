"""The sparse conv's compute layouts against each other, layer by layer, on a real detection.

    python bench/bench_conv_layouts.py [--checkpoint CKPT | --config NAME] [--data DIR] [--repeats 7]
                                       [--threads 2] [--detections 20]

Records every kernel-map conv of one detection of the shipped erf-cpu (or another checkpoint,
or an untrained network of a config) on frame 0 of a graspd dataset (bench_detector's frame),
then times each layer's forward (no grad) in each layout, one after the other, median of the
repeats:
- per offset, graspd's (models/sparse_conv.py apply_kernel_map): one gather of all pairs, a
  matmul per kernel offset into one buffer, one index_add_;
- im2col: a (sites, K^3 * Cin) gather with a zero row for empty offsets and one matmul;
- hybrid: im2col where its gather holds at most IM2COL_MAX_ELEMENTS values and at least
  IM2COL_MIN_FILL of the (site, offset) cells hold a pair, else per offset;
- padded bmm: every offset's pairs padded to the largest count, one gather, one bmm, one
  index_add_;
- fused: gather, matmul and index_add_ per offset through two buffers reused across offsets
  (sized to the largest offset's pairs).
Prints each layer (kernel, channels, output sites, the share of the K^3 offsets that hold a
site), the times, the largest difference from the per-offset output, the totals, and the
achieved GFLOP/s of the per-offset and hybrid layouts against a plain 1024^3 matmul. Then
whole detections in one process, alternating graspd's layout with the hybrid one (each
map's im2col index built once per detection, as new clouds need): the medians of the total
and the backbone, and how far the grasps moved. The layouts other than graspd's live here only:
docs/RESULTS.md "Sixth pass" measured them and kept graspd's.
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
from graspd.models.config import model_config
from graspd.models.detector import DetectOptions, GraspDetector
from graspd.models.network import GraspNetwork
from graspd.models.process_settings import configure_process
from graspd.models.sparse_conv import KernelMap

sys.path.insert(0, str(Path(__file__).parent))
from bench_detector import frame_points  # noqa: E402 - the same frame as the detector's bench
from common import add_checkpoint_argument, add_frame_argument, add_repeats_argument, add_threads_argument  # noqa: E402

graspd_conv = sparse_conv.apply_kernel_map  # the per-offset layout


def record_convs(detector: GraspDetector, points) -> list[tuple[Tensor, Tensor, KernelMap]]:
    """(feats, weight, kernel map) of every apply_kernel_map call of one detection."""
    calls: list[tuple[Tensor, Tensor, KernelMap]] = []

    def recording(feats: Tensor, weight: Tensor, kmap: KernelMap) -> Tensor:
        calls.append((feats.detach(), weight.detach(), kmap))
        return graspd_conv(feats, weight, kmap)

    sparse_conv.apply_kernel_map = recording
    try:
        with torch.no_grad():
            detector.detect(points, DetectOptions())
    finally:
        sparse_conv.apply_kernel_map = graspd_conv
    return calls


def pair_count(kmap: KernelMap) -> int:
    """The (input, output) pairs a map sums over, its identity offset's included."""
    return len(kmap.in_idx) + (kmap.num_out if kmap.identity is not None else 0)


IM2COL_MAX_ELEMENTS = 1 << 21  # the hybrid's limits: 8 MiB of float32 gathered
IM2COL_MIN_FILL = 0.25  # a transposed kernel-2 conv has 1/8; submanifold 3^3 on surfaces 0.3-0.5


def im2col_index(kmap: KernelMap, num_offsets: int, num_in: int) -> Tensor:
    """(num_out * num_offsets,): the input row of each (output site, offset), num_in where empty."""
    index = torch.full((kmap.num_out, num_offsets), num_in, dtype=torch.int64)
    if kmap.offsets:
        offset = torch.repeat_interleave(torch.tensor(kmap.offsets), torch.tensor(kmap.counts))
        index[kmap.out_idx, offset] = kmap.in_idx
    if kmap.identity is not None:
        index[:, kmap.identity] = torch.arange(kmap.num_out)
    return index.view(-1)


def im2col_conv(feats: Tensor, weight: Tensor, index: Tensor) -> Tensor:
    num_offsets, cin, cout = weight.shape
    padded = torch.cat([feats, feats.new_zeros((1, cin))])
    return padded.index_select(0, index).view(-1, num_offsets * cin).mm(weight.reshape(-1, cout))


def im2col_pays(kmap: KernelMap, num_offsets: int, cin: int) -> bool:
    cells = kmap.num_out * num_offsets
    return (num_offsets > 1 and cells * cin <= IM2COL_MAX_ELEMENTS
            and pair_count(kmap) >= IM2COL_MIN_FILL * cells)


_detection_indices: dict[int, tuple[KernelMap, Tensor]] = {}  # one detection's im2col indices


def hybrid_conv(feats: Tensor, weight: Tensor, kmap: KernelMap) -> Tensor:
    """The hybrid layout, building each map's im2col index once per detection (a new cloud has
    new maps; the layers that share a map share its index)."""
    if not im2col_pays(kmap, weight.shape[0], weight.shape[1]):
        return graspd_conv(feats, weight, kmap)
    entry = _detection_indices.get(id(kmap))
    if entry is None or entry[0] is not kmap:
        entry = _detection_indices[id(kmap)] = (kmap, im2col_index(kmap, weight.shape[0], len(feats)))
    return im2col_conv(feats, weight, entry[1])


def im2col(feats: Tensor, weight: Tensor, kmap: KernelMap) -> Callable[[], Tensor]:
    index = im2col_index(kmap, weight.shape[0], len(feats))
    return lambda: im2col_conv(feats, weight, index)


def hybrid(feats: Tensor, weight: Tensor, kmap: KernelMap) -> Callable[[], Tensor]:
    if im2col_pays(kmap, weight.shape[0], weight.shape[1]):
        return im2col(feats, weight, kmap)
    return lambda: graspd_conv(feats, weight, kmap)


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


LAYOUTS = {"im2col": im2col, "hybrid": hybrid, "padded bmm": padded_bmm, "fused": fused}


@contextlib.contextmanager
def hybrid_layout():
    """One detection in the hybrid layout."""
    _detection_indices.clear()
    sparse_conv.apply_kernel_map = hybrid_conv
    try:
        yield
    finally:
        sparse_conv.apply_kernel_map = graspd_conv
        _detection_indices.clear()


def detection_ab(detector: GraspDetector, points: np.ndarray, runs: int) -> None:
    """Alternating detections, graspd's layout against the hybrid one, same seeds."""
    layouts = {"per offset": contextlib.nullcontext, "hybrid": hybrid_layout}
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
    print(f"hybrid / per offset: total {medians['hybrid']['total'] / medians['per offset']['total']:.3f}, "
          f"backbone {medians['hybrid']['backbone'] / medians['per offset']['backbone']:.3f}")
    a, b = grasps["per offset"], grasps["hybrid"]
    if a.shape != b.shape or not len(a):
        print(f"grasps of the last seed: {len(a)} per offset against {len(b)} hybrid")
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
    add_checkpoint_argument(parser)
    parser.add_argument("--config", default=None, help="an untrained network of this config instead")
    add_frame_argument(parser)
    add_repeats_argument(parser, default=7)
    add_threads_argument(parser)
    parser.add_argument("--detections", type=int, default=20, help="alternating pairs of whole detections")
    args = parser.parse_args()
    configure_process()
    torch.set_num_threads(args.threads)
    detector = (GraspDetector(GraspNetwork(model_config(args.config))) if args.config
                else GraspDetector.from_checkpoint(args.checkpoint))
    points = frame_points(args.data)
    calls = [c for c in record_convs(detector, points) if c[1].shape[0] > 1]  # 1x1: one matmul in any layout
    totals = dict.fromkeys(["per offset", *LAYOUTS], 0.0)
    flops = 0.0
    print(f"{'layer':24s} {'fill':>5s} " + " ".join(f"{name:>11s}" for name in totals) + "  max |diff|")
    with torch.no_grad():
        for feats, weight, kmap in calls:
            num_offsets, cin, cout = weight.shape
            pairs = pair_count(kmap)
            reference = graspd_conv(feats, weight, kmap)
            runs = {"per offset": lambda f=feats, w=weight, m=kmap: graspd_conv(f, w, m)}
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
    for name in ("per offset", "hybrid"):
        achieved = flops / (totals[name] / 1e3)
        print(f"{name}: {achieved / 1e9:.1f} GFLOP/s of the pairs' FLOPs, {achieved / plain:.0%} of a plain "
              f"1024^3 matmul's {plain / 1e9:.1f} GFLOP/s")
    if args.detections:
        detection_ab(detector, points, args.detections)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
