"""The sparse conv's compute layout against three others, layer by layer, on a real detection.

    python bench/bench_conv_layouts.py [--checkpoint CKPT] [--data DIR] [--repeats 7] [--threads 2]

Records every kernel-map conv of one detection of the shipped erf-cpu on frame 0 of a graspd
dataset (bench_detector's frame), then times each layer's forward (no grad) in four layouts,
alternating, median of the repeats:
- kernel map: graspd's (models/sparse_conv.py): one gather of all pairs, a matmul per
  kernel offset into one buffer, one index_add_;
- im2col: a (sites, K^3 * Cin) gather with a zero row for empty offsets and one matmul;
- padded bmm: every offset's pairs padded to the largest count, one gather, one bmm, one
  index_add_;
- fused: gather, matmul and index_add_ per offset through reused buffers (cache-sized).
Prints each layer (kernel, channels, output sites, the share of the K^3 offsets that hold a
site), the four times, the largest difference from the kernel-map output, the totals, and
the achieved GFLOP/s of the kernel map's matmuls against a plain 1024^3 matmul.
The layouts other than graspd's live here only: they are what docs/RESULTS.md measured
against it ("Sixth pass").
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
from torch import Tensor

import graspd.models.sparse_conv as sparse_conv
from graspd.models.detector import DetectOptions, GraspDetector
from graspd.models.process_settings import configure_process
from graspd.models.sparse_conv import KernelMap

sys.path.insert(0, str(Path(__file__).parent))
from bench_detector import frame_points  # noqa: E402 - the same frame as the detector's bench


def record_convs(detector: GraspDetector, points) -> list[tuple[Tensor, Tensor, KernelMap]]:
    """(feats, weight, kernel map) of every apply_kernel_map call of one detection."""
    calls: list[tuple[Tensor, Tensor, KernelMap]] = []
    original = sparse_conv.apply_kernel_map

    def recording(feats: Tensor, weight: Tensor, kmap: KernelMap) -> Tensor:
        calls.append((feats.detach(), weight.detach(), kmap))
        return original(feats, weight, kmap)

    sparse_conv.apply_kernel_map = recording
    try:
        with torch.no_grad():
            detector.detect(points, DetectOptions())
    finally:
        sparse_conv.apply_kernel_map = original
    return calls


def im2col(feats: Tensor, weight: Tensor, kmap: KernelMap) -> Callable[[], Tensor]:
    num_offsets, cin, cout = weight.shape
    table = torch.full((num_offsets, kmap.num_out), len(feats), dtype=torch.int64)  # the zero row
    for k, rows in sparse_conv._segments(kmap):
        table[k, kmap.out_idx[rows]] = kmap.in_idx[rows]
    if kmap.identity is not None:
        table[kmap.identity] = torch.arange(kmap.num_out)
    index = table.t().reshape(-1)
    flat_weight = weight.reshape(num_offsets * cin, cout)

    def run() -> Tensor:
        padded = torch.cat([feats, feats.new_zeros(1, cin)])
        return padded.index_select(0, index).view(kmap.num_out, num_offsets * cin).mm(flat_weight)

    return run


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


LAYOUTS = {"im2col": im2col, "padded bmm": padded_bmm, "fused": fused}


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
    args = parser.parse_args()
    configure_process()
    torch.set_num_threads(args.threads)
    calls = [c for c in record_convs(GraspDetector.from_checkpoint(args.checkpoint), frame_points(args.data))
             if c[1].shape[0] > 1]  # 1x1 convs are one matmul in every layout
    totals = dict.fromkeys(["kernel map", *LAYOUTS], 0.0)
    mm_flops = mm_seconds = 0.0
    print(f"{'layer':24s} {'fill':>5s} " + " ".join(f"{name:>11s}" for name in totals) + "  max |diff|")
    with torch.no_grad():
        for feats, weight, kmap in calls:
            num_offsets, cin, cout = weight.shape
            pairs = len(kmap.in_idx) + (kmap.num_out if kmap.identity is not None else 0)
            reference = sparse_conv.apply_kernel_map(feats, weight, kmap)
            runs = {"kernel map": lambda f=feats, w=weight, m=kmap: sparse_conv.apply_kernel_map(f, w, m)}
            runs |= {name: make(feats, weight, kmap) for name, make in LAYOUTS.items()}
            times = {name: median_ms(fn, args.repeats) for name, fn in runs.items()}
            diff = max(float((fn() - reference).abs().max()) for fn in runs.values())
            for name, ms in times.items():
                totals[name] += ms
            gathered = feats.index_select(0, kmap.in_idx)

            def matmuls(g=gathered, w=weight, m=kmap) -> Tensor:
                for k, rows in sparse_conv._segments(m):
                    g[rows].mm(w[k])
                return g

            mm_seconds += median_ms(matmuls, args.repeats) / 1e3
            mm_flops += 2.0 * len(kmap.in_idx) * cin * cout
            label = f"K={num_offsets} {cin}->{cout} x{kmap.num_out}"
            print(f"{label:24s} {pairs / (kmap.num_out * num_offsets):5.2f} "
                  + " ".join(f"{times[name]:8.2f} ms" for name in totals) + f"  {diff:.1e}")
    print(f"{'total':24s} {'':5s} " + " ".join(f"{ms:8.1f} ms" for ms in totals.values()))
    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    plain = 2 * 1024**3 / (median_ms(lambda: a.mm(b), args.repeats) / 1e3)
    print(f"kernel map's per-offset matmuls: {mm_flops / mm_seconds / 1e9:.1f} GFLOP/s; plain 1024^3 "
          f"matmul {plain / 1e9:.1f} GFLOP/s ({mm_flops / mm_seconds / plain:.0%})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
