"""A soak of grasp-server: concurrent clients with mixed traffic for many minutes.

    python bench/soak_server.py [--minutes 10] [--clients 8] [--checkpoint PT]
                                [--segmentation PT|plane-dbscan] [--out runs/soak]

grasp-server (the shipped model unless told; one detection slot, a queue of 6) takes
``--clients`` threads calling DetectGrasps back to back: depth images and point clouds, GBS
on and off, deadlines of 60 s and of 0.4 s. Expected answers: OK; RESOURCE_EXHAUSTED when the
queue is full (counted; the client then waits 0.5 s); DEADLINE_EXCEEDED only for the short
deadlines. Anything else is an unexpected error. Every 5 s the server's RSS, open file
descriptors and threads are sampled. Prints the counts, p50 / p99 latency of the first and
the last minute, and the growth of RSS, descriptors and threads after the first minute
(warm-up); writes the samples to OUT/samples.csv and the RSS curve to OUT/rss.svg.
"""

from __future__ import annotations

import argparse
import collections
import csv
import statistics
import threading
import time
from pathlib import Path

import grpc
import numpy as np
from server_args import add_model_arguments, model_flags  # bench/, beside this script

from graspd.client import wire
from graspd.client.local_server import LocalServer
from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.client.proto.graspd.v1 import graspd_pb2_grpc as pb_grpc
from graspd.core.camera import REALSENSE_D435

SHORT_DEADLINE_S, LONG_DEADLINE_S = 0.4, 60.0
SAMPLE_PERIOD_S = 5.0
BACKOFF_S = 0.5
WARM_UP_S = 60.0


def requests(rng: np.random.Generator) -> list[pb.DetectGraspsRequest]:
    """Depth images (a 640 x 480 table with boxes) and clouds, GBS on and off."""
    out = []
    for balanced in (False, True):
        depth = np.full(REALSENSE_D435.shape, 0.7, dtype=np.float32)
        for _ in range(6):
            r, c = rng.integers(60, 400), rng.integers(60, 560)
            depth[r:r + 40, c:c + 50] = rng.uniform(0.62, 0.67)
        out.append(pb.DetectGraspsRequest(depth_image=wire.depth_to_proto(depth, REALSENSE_D435),
                                          balanced_sampling=balanced))
        table = np.c_[rng.uniform(-0.25, 0.25, (8000, 2)), np.full(8000, 0.6)]
        box = rng.uniform((-0.04, -0.03, 0.54), (0.04, 0.03, 0.6), (3000, 3))
        cloud = np.concatenate([table, box]).astype(np.float32)
        out.append(pb.DetectGraspsRequest(point_cloud=wire.points_to_proto(cloud),
                                          balanced_sampling=balanced))
    return out


def process_stats(pid: int) -> tuple[float, int, int]:
    """(RSS MB, open file descriptors, threads) of a process."""
    status = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines())
    rss = int(status["VmRSS"].split()[0]) / 1024
    return rss, len(list(Path(f"/proc/{pid}/fd").iterdir())), int(status["Threads"])


def client_loop(target: str, pool: list[pb.DetectGraspsRequest], seed: int, end: float,
                results: list[tuple[float, float, str, bool]]) -> None:
    """Calls until ``end`` (time.time()); appends (call time, latency s, status, short deadline)."""
    rng = np.random.default_rng(seed)
    stub = pb_grpc.GraspDetectorStub(grpc.insecure_channel(target))
    while (now := time.time()) < end:
        request = pool[int(rng.integers(len(pool)))]
        short = bool(rng.random() < 0.2)
        start = time.perf_counter()
        try:
            stub.DetectGrasps(request, timeout=SHORT_DEADLINE_S if short else LONG_DEADLINE_S)
            code = "OK"
        except grpc.RpcError as err:
            code = err.code().name
        results.append((now, time.perf_counter() - start, code, short))
        if code == "RESOURCE_EXHAUSTED":
            time.sleep(BACKOFF_S)  # what a client should do when the queue is full


def rss_svg(samples: list[tuple[float, float, int, int]], path: Path) -> None:
    """The RSS curve as a plain SVG (no plotting library is a dependency)."""
    w, h, m = 480, 220, 48
    t = np.array([s[0] for s in samples])
    rss = np.array([s[1] for s in samples])
    lo, hi = 0.0, max(rss.max() * 1.1, 1.0)
    xs = m + t / max(t.max(), 1) * (w - m - 10)
    ys = h - m + (m - h + 20) * (rss - lo) / (hi - lo)
    points = " ".join(f"{x:.1f},{y:.1f}" for x, y in zip(xs, ys, strict=True))
    svg = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif">',
           f'<rect width="{w}" height="{h}" fill="white"/>',
           f'<rect x="{m}" y="20" width="{w - m - 10}" height="{h - m - 20}" fill="none" stroke="#999"/>',
           f'<text x="{w / 2}" y="14" text-anchor="middle" font-size="12">'
           "grasp-server RSS during the soak</text>",
           f'<text x="{m - 4}" y="24" text-anchor="end" font-size="9">{hi:.0f} MB</text>',
           f'<text x="{m - 4}" y="{h - m}" text-anchor="end" font-size="9">0</text>',
           f'<text x="{w - 10}" y="{h - m + 14}" text-anchor="end" font-size="9">{t.max():.0f} s</text>',
           f'<polyline points="{points}" fill="none" stroke="#1f77b4" stroke-width="1.5"/>', "</svg>"]
    path.write_text("\n".join(svg))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--clients", type=int, default=8)
    add_model_arguments(parser)
    parser.add_argument("--out", type=Path, default=Path("runs/soak"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    pool = requests(np.random.default_rng(0))
    flags = [*model_flags(args), "--max-concurrency", "1", "--max-queue", "6"]
    results: list[tuple[float, float, str, bool]] = []
    samples: list[tuple[float, float, int, int]] = []
    with LocalServer(flags, log=args.out / "server.log") as server:
        server.wait_serving()
        start = time.time()
        end = start + 60 * args.minutes
        threads = [threading.Thread(target=client_loop, args=(server.target, pool, i, end, results))
                   for i in range(args.clients)]
        for thread in threads:
            thread.start()
        while time.time() < end:
            samples.append((time.time() - start, *process_stats(server.process.pid)))
            time.sleep(SAMPLE_PERIOD_S)
        for thread in threads:
            thread.join()
        samples.append((time.time() - start, *process_stats(server.process.pid)))
        alive = server.process.poll() is None
    results = [(t - start, *rest) for t, *rest in results]
    with open(args.out / "samples.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["seconds", "rss_mb", "fds", "threads"])
        writer.writerows(samples)
    rss_svg(samples, args.out / "rss.svg")
    codes = collections.Counter(code for _, _, code, _ in results)
    unexpected = [r for r in results if not (r[2] in ("OK", "RESOURCE_EXHAUSTED")
                                             or (r[2] == "DEADLINE_EXCEEDED" and r[3]))]
    print(f"{len(results)} calls by {args.clients} clients in {args.minutes:g} min; "
          + ", ".join(f"{c} {n}" for c, n in codes.most_common())
          + f"; unexpected errors: {len(unexpected)}; server still running: {alive}")
    span = 60 * args.minutes
    for name, lo, hi in (("first minute", 0, 60), ("last minute", span - 60, span)):
        ok = sorted(1e3 * lat for t, lat, code, _ in results if code == "OK" and lo <= t < hi)
        if ok:
            print(f"  {name}: {len(ok)} OK, latency p50 {statistics.median(ok):.0f} ms, "
                  f"p99 {ok[min(len(ok) - 1, int(0.99 * len(ok)))]:.0f} ms")
    warm = next(s for s in samples if s[0] >= WARM_UP_S) if samples[-1][0] >= WARM_UP_S else samples[0]
    last = samples[-1]
    growth = 100 * (last[1] / warm[1] - 1)
    print(f"  RSS {warm[1]:.0f} MB after warm-up -> {last[1]:.0f} MB ({growth:+.1f} %), "
          f"max {max(s[1] for s in samples):.0f} MB; file descriptors {warm[2]} -> {last[2]}; "
          f"threads {warm[3]} -> {last[3]}")
    print(f"wrote {args.out / 'samples.csv'} and {args.out / 'rss.svg'}")


if __name__ == "__main__":
    main()
