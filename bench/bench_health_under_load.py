"""How fast grasp-server's health check answers while it works on a worst-case request.

    python bench/bench_health_under_load.py [--points 1000000] [--seeds 2048] [--requests 3]
                                            [--checkpoint PT] [--segmentation PT|plane-dbscan]

The request is the heaviest the limits allow: a cloud of ``--points`` points (a rough
0.8 x 0.8 m table 0.8 m away with 40 boxes on it, no workspace), GBS on (so the segmenter
runs on the whole cloud) and ``--seeds`` seed points. While each such request runs, a
second client calls the health service every 20 ms; prints the detection's time and the
health calls' latency (median, p99, max) during it. Target: max <= 100 ms. Health runs on
the server's gRPC threads, so any step of the detection that holds the GIL shows here.
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time

import numpy as np
from server_args import add_model_arguments, model_flags  # bench/, beside this script

from graspd.client import wire
from graspd.client.local_server import LocalServer
from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.client.sdk import GraspClient

HEALTH_PERIOD_S = 0.02


def heavy_cloud(n: int, rng: np.random.Generator) -> np.ndarray:
    table = np.c_[rng.uniform(-0.4, 0.4, (n * 3 // 4, 2)), 0.8 + rng.normal(0, 0.004, n * 3 // 4)]
    boxes = []
    per_box = (n - len(table)) // 40
    for centre in rng.uniform((-0.35, -0.35), (0.35, 0.35), (40, 2)):
        size = rng.uniform(0.02, 0.08, 3)
        box = rng.uniform(-size / 2, size / 2, (per_box, 3)) + (*centre, 0.8 - size[2] / 2)
        boxes.append(box)
    return np.concatenate([table, *boxes]).astype(np.float32)


def probe(client: GraspClient, done: threading.Event, latencies: list[float]) -> None:
    """Health calls every HEALTH_PERIOD_S until ``done``, their latencies in seconds."""
    while not done.is_set():
        start = time.perf_counter()
        client.health()
        latencies.append(time.perf_counter() - start)
        time.sleep(HEALTH_PERIOD_S)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--seeds", type=int, default=2048)
    parser.add_argument("--requests", type=int, default=3)
    add_model_arguments(parser)
    args = parser.parse_args()
    cloud = heavy_cloud(args.points, np.random.default_rng(0))
    request = pb.DetectGraspsRequest(point_cloud=wire.points_to_proto(cloud), balanced_sampling=True,
                                     num_seeds=args.seeds)
    flags = model_flags(args)
    with LocalServer(flags) as server:
        server.wait_serving()
        with GraspClient(server.target, timeout=600.0) as client, \
                GraspClient(server.target, timeout=10.0) as prober:
            client.detect(request)  # warm: the first large request grows the server's buffers
            for i in range(args.requests):
                latencies: list[float] = []
                done = threading.Event()
                thread = threading.Thread(target=probe, args=(prober, done, latencies))
                start = time.perf_counter()
                thread.start()
                result = client.detect(request)
                seconds = time.perf_counter() - start
                done.set()
                thread.join()
                ms = sorted(1e3 * x for x in latencies)
                p99 = ms[min(len(ms) - 1, int(0.99 * len(ms)))]
                stages = ", ".join(f"{k} {v:.0f}" for k, v in result.timings_ms.items() if v >= 50)
                print(f"request {i}: {len(cloud)} points, {args.seeds} seeds, GBS: {seconds:.2f} s "
                      f"(stages >= 50 ms: {stages}); health during it: {len(ms)} calls, median "
                      f"{statistics.median(ms):.1f} ms, p99 {p99:.1f} ms, max {ms[-1]:.1f} ms")


if __name__ == "__main__":
    main()
