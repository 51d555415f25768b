"""What gRPC costs: DetectGrasps through a local grasp-server vs the same detection in process,
and throughput with 1, 2 and 4 concurrent clients.

    python bench/bench_grpc.py [--checkpoint PT] [--segmentation PT|plane-dbscan] [--data DIR]
                               [--runs 20] [--threads 2] [--balanced] [--block 5]

The input is frame 0 of scene 0 of a graspd dataset (default data/seen) as a depth image,
or a rendered sim_client scene when no dataset is there. The in-process path is the
server's own engine (request decoding + detection) in this process with the same torch
threads; both paths run the same request, in alternating blocks of ``--block`` runs, so
load drifts hit both alike. The first run of each block is not counted: it starts while
the other process's OpenMP threads still spin-wait after its last detection, on the same
two cores (with strict alternation the ratio moved 1.06-1.29 between runs). A robot's
controller calls the server back to back, with no torch of its own running.
Prints medians and the ratio.
"""

from __future__ import annotations

import argparse
import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch

from graspd.client import wire
from graspd.client.camera import CameraIntrinsics
from graspd.client.local_server import LocalServer
from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.client.sdk import GraspClient
from graspd.models.process_settings import configure_process
from graspd.models.segmentation import PLANE_DBSCAN
from graspd.models.shipped import SHIPPED_GRASP_CHECKPOINT, SHIPPED_SEGMENTATION_CHECKPOINT
from graspd.server.config import SERVER_LIMITS
from graspd.server.engine import DetectionEngine
from graspd.server.requests import decode_request


def load_frame(data: Path) -> tuple[np.ndarray, CameraIntrinsics]:
    if (data / "dataset.json").is_file():
        from graspd.training.dataset_format import FrameRecord, frame_path
        from graspd.training.datasets import intrinsics_from_matrix

        record = FrameRecord.load(frame_path(data, 0, 0))
        return record.depth_m.astype(np.float32), intrinsics_from_matrix(record.K, record.depth.shape)
    from graspd.sim_client.demo import demo_observation

    scene, observation = demo_observation(8, seed=0)
    scene.close()
    return observation.depth, observation.intrinsics


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_GRASP_CHECKPOINT)
    parser.add_argument("--segmentation", default=str(SHIPPED_SEGMENTATION_CHECKPOINT))
    parser.add_argument("--data", type=Path, default=Path("data/seen"))
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--balanced", action="store_true", help="GBS over the segmenter")
    parser.add_argument("--block", type=int, default=5,
                        help="runs per path before switching to the other (module docstring)")
    args = parser.parse_args()

    depth, intrinsics = load_frame(args.data)
    request = pb.DetectGraspsRequest(depth_image=wire.depth_to_proto(depth, intrinsics),
                                     balanced_sampling=args.balanced)
    valid = int((depth > 0).sum())
    print(f"input: {intrinsics.width} x {intrinsics.height} depth image, {valid} valid pixels; "
          f"{args.threads} torch threads, balanced={args.balanced}")

    configure_process()  # what grasp-server does at start, so both paths run alike
    torch.set_num_threads(args.threads)
    segmentation = None if args.segmentation == PLANE_DBSCAN else Path(args.segmentation)
    engine = DetectionEngine.load(args.checkpoint, segmentation)
    engine.warm_up()
    gripper = engine.detector.collision.gripper

    def in_process() -> float:
        start = time.perf_counter()
        engine.detect(decode_request(request, SERVER_LIMITS, gripper), lambda: None, lambda: True)
        return time.perf_counter() - start

    flags = ["--checkpoint", str(args.checkpoint), "--segmentation", args.segmentation,
             "--torch-threads", str(args.threads), "--max-concurrency", "1", "--max-queue", "16"]
    with LocalServer(flags) as server:
        server.wait_serving()
        with GraspClient(server.target, timeout=120.0) as client:
            def through_grpc() -> float:
                start = time.perf_counter()
                client.detect(request)
                return time.perf_counter() - start

            through_grpc()  # connect
            local, remote = [], []
            for _ in range(max(1, args.runs // args.block)):
                for path, times in ((in_process, local), (through_grpc, remote)):
                    block = [path() for _ in range(args.block + 1)]
                    times.extend(block[1:])  # the first pays for the other process's last run
            lo, rpc = statistics.median(local), statistics.median(remote)
            print(f"latency, median of {len(local)} (blocks of {args.block}): in process {1e3 * lo:.1f} ms, "
                  f"through gRPC {1e3 * rpc:.1f} ms, ratio {rpc / lo:.3f} (+{100 * (rpc / lo - 1):.1f} %)")

            for clients in (1, 2, 4):
                per_client = max(2, args.runs // clients)
                start = time.perf_counter()
                with ThreadPoolExecutor(clients) as pool:
                    latencies = list(pool.map(lambda _: through_grpc(), range(per_client * clients)))
                wall = time.perf_counter() - start
                print(f"{clients} concurrent client(s): {per_client * clients / wall:.2f} requests/s, "
                      f"median latency {1e3 * statistics.median(latencies):.0f} ms "
                      f"(server: 1 detection at a time)")


if __name__ == "__main__":
    main()
