"""Sparse ResUNet speed on a table-top surface scene, 5 mm voxels, at 2 torch threads.

    python bench/bench_sparse_conv.py [--repeats 10] [--threads 2] [--points 20000] [--device cpu]

The scene is what a camera sees of a cluttered table: the table plane plus the upper halves
of spheres and the tops and sides of boxes, sampled as points and voxelised at 5 mm as GSNet
does (docs/CONVENTIONS.md "Network"). Every run starts from a fresh SparseTensor, so kernel-map building
is inside the figures (a server sees a new scene each call); "maps" is that part alone.
Prints the voxel count, parameters, the conv FLOPs actually done, median and min-max of the
runs, and a plain matmul's GFLOP/s on the same machine. docs/CONVENTIONS.md "Measured": a
15M-parameter UNet on 14k voxels ran 126 ms forward, 528 ms forward+backward.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import torch
from common import add_repeats_argument, add_threads_argument  # bench/, beside this script

from graspd.models.backbone import RESUNET_CPU, RESUNET_PAPER, ResUNet, ResUNetConfig
from graspd.models.config import VOXEL_SIZE
from graspd.models.sparse_conv import MapCache, SparseConv3d, SparseTensor, sparse_quantize


def table_scene(num_points: int, seed: int = 0) -> torch.Tensor:
    """(num_points, 3) float32 points, metres: a 0.8 x 0.7 m table with 4 spheres and 3 boxes."""
    rng = np.random.default_rng(seed)
    parts: list[tuple[float, Callable[[int], np.ndarray]]] = []

    def table(n: int) -> np.ndarray:
        return np.stack([rng.uniform(-0.4, 0.4, n), rng.uniform(-0.35, 0.35, n), np.zeros(n)], axis=1)

    parts.append((0.8 * 0.7, table))
    for cx, cy, r in [(-0.12, -0.08, 0.04), (0.1, 0.1, 0.05), (0.0, -0.12, 0.03), (0.15, -0.05, 0.035)]:
        def sphere(n: int, cx=cx, cy=cy, r=r) -> np.ndarray:
            v = rng.normal(size=(n, 3))
            v[:, 2] = np.abs(v[:, 2])  # the camera sees the upper half
            return v / np.linalg.norm(v, axis=1, keepdims=True) * r + (cx, cy, r)

        parts.append((2 * np.pi * r * r, sphere))
    for cx, cy, (sx, sy, sz) in [(-0.05, 0.1, (0.08, 0.06, 0.1)), (0.12, 0.0, (0.05, 0.05, 0.05)),
                                 (-0.18, 0.08, (0.04, 0.12, 0.03))]:
        def box(n: int, cx=cx, cy=cy, sx=sx, sy=sy, sz=sz) -> np.ndarray:
            # top face and the four sides, each sampled in proportion to its area
            areas = np.array([sx * sy, sx * sz, sx * sz, sy * sz, sy * sz])
            face = rng.choice(5, n, p=areas / areas.sum())
            u, w = rng.uniform(-0.5, 0.5, n), rng.uniform(0, 1, n)
            p = np.empty((n, 3))
            p[:, 0] = np.select([face < 3, face == 3], [u * sx, -sx / 2], sx / 2)
            p[:, 1] = np.select([face == 0, face == 1, face == 2], [w * sy - sy / 2, -sy / 2, sy / 2], u * sy)
            p[:, 2] = np.where(face == 0, sz, w * sz)
            return p + (cx, cy, 0.0)

        parts.append((sx * sy + 2 * (sx + sy) * sz, box))
    areas = np.array([a for a, _ in parts])
    counts = rng.multinomial(num_points, areas / areas.sum())
    points = np.concatenate([sample(int(n)) for (_, sample), n in zip(parts, counts, strict=True)])
    return torch.from_numpy(points.astype(np.float32))


def conv_flops(model: torch.nn.Module, x: SparseTensor) -> float:
    """Multiply-adds x 2 of every sparse conv in one forward (pairs actually computed)."""
    total = 0.0

    def hook(conv: SparseConv3d, args: tuple, out: SparseTensor) -> None:
        nonlocal total
        inp, s, k = args[0], args[0].tensor_stride, conv.kernel_size
        if conv.stride == 1:
            kmap = inp.maps.submanifold_map(inp.coords, k, s)
        elif not conv.transposed:
            kmap = inp.maps.downsample_map(inp.coords, k, s)
        else:
            kmap = inp.maps.upsample_map(inp.coords, out.coords, k, s)
        pairs = len(kmap.in_idx) + (kmap.num_out if kmap.identity is not None else 0)
        total += 2.0 * pairs * conv.in_channels * conv.out_channels

    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, SparseConv3d)]
    with torch.no_grad():
        model(x)
    for h in handles:
        h.remove()
    return total


def timed(fn: Callable[[], object], repeats: int, device: torch.device) -> list[float]:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append(1e3 * (time.perf_counter() - start))
    return times


def matmul_gflops(repeats: int, n: int = 2048) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    return 2 * n**3 / np.median(timed(lambda: a @ b, repeats, torch.device("cpu"))) / 1e6


class TimedMapCache(MapCache):
    """A MapCache that adds up the seconds spent building entries (outermost builds only)."""

    def __init__(self, device: torch.device) -> None:
        super().__init__()
        self.device, self.seconds, self._depth = device, 0.0, 0

    def get(self, tag, tensors, params, build):
        def timed_build():
            self._depth += 1
            start = time.perf_counter()
            try:
                return build()
            finally:
                self._depth -= 1
                if self._depth == 0:
                    if self.device.type == "cuda":
                        torch.cuda.synchronize()
                    self.seconds += time.perf_counter() - start

        return super().get(tag, tensors, params, timed_build)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_repeats_argument(parser, default=10)
    add_threads_argument(parser)
    parser.add_argument("--points", type=int, default=20_000)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)

    points = table_scene(args.points)
    coords, _ = sparse_quantize([points], VOXEL_SIZE)
    coords = coords.to(device)
    print(f"{args.points} points -> {len(coords)} voxels at {VOXEL_SIZE * 1e3:g} mm; "
          f"torch {torch.__version__}, {args.threads} threads, {device}")
    print(f"plain fp32 matmul 2048^2: {matmul_gflops(args.repeats):.0f} GFLOP/s")

    def fresh() -> SparseTensor:
        maps = TimedMapCache(device)
        x = SparseTensor(coords.clone(), torch.ones(len(coords), 3, device=device), maps=maps)
        maps.seconds = 0.0  # the entry point's sort is not a layer's map
        return x

    print(f"{'preset':>14} {'params':>8} {'GFLOP':>6} {'what':>16} {'median ms':>10} {'min':>7} "
          f"{'max':>7} {'GFLOP/s':>8}")
    presets: dict[str, ResUNetConfig] = {"RESUNET_PAPER": RESUNET_PAPER, "RESUNET_CPU": RESUNET_CPU}
    for name, config in presets.items():
        model = ResUNet(config).to(device)
        params = sum(p.numel() for p in model.parameters())
        flops = conv_flops(model, fresh())
        maps_ms: list[float] = []

        def infer(model=model, maps_ms=maps_ms) -> None:
            x = fresh()
            with torch.no_grad():
                model(x)
            maps_ms.append(1e3 * x.maps.seconds)

        def train_step(model=model) -> None:
            model(fresh()).feats.square().mean().backward()

        model.eval()
        forward = timed(infer, args.repeats, device)
        model.train()
        step = timed(train_step, args.repeats, device)
        # backward costs two matmuls per forward one (input and weight gradients)
        for what, times, work in [("forward (eval)", forward, flops), ("maps in it", maps_ms[1:], 0.0),
                                  ("forward+backward", step, 3 * flops)]:
            rate = f"{work / np.median(times) / 1e6:>8.0f}" if work else ""
            print(f"{name:>14} {params / 1e6:>7.2f}M {flops / 1e9:>6.1f} {what:>16} "
                  f"{np.median(times):>10.1f} {min(times):>7.1f} {max(times):>7.1f} {rate}")

if __name__ == "__main__":
    main()
