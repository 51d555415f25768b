"""What gRPC costs: DetectGrasps through a grasp server on a loopback socket vs the same
detection called directly on that server's engine, and throughput with 1, 2 and 4 clients.

    python bench/bench_grpc.py [--checkpoint PT] [--segmentation PT|plane-dbscan] [--data DIR]
                               [--runs 20] [--threads 2] [--balanced]

The input is frame 0 of scene 0 of a graspd dataset (default data/seen) as a depth image,
or a rendered sim_client scene when no dataset is there. The server is grasp-server's own
``GraspServer`` (health, reflection, metrics, the servicer, the engine's detection thread),
started in this process so that both paths run on the same engine in the same process and
alternate request by request: the difference is what the RPC adds (serialisation, loopback
HTTP/2, the servicer). Two processes each holding the model differ by 10-30 % in backbone
time from one start to the next, whichever process serves (docs/RESULTS.md), which would
drown the RPC's few milliseconds. Prints medians and the ratio.
"""

from __future__ import annotations

import argparse
import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from common import (  # bench/, beside this script
    add_frame_argument,
    add_model_arguments,
    add_runs_argument,
    add_threads_argument,
    model_flags,
)

from graspd.client import wire
from graspd.client.local_server import free_port
from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.client.sdk import GraspClient
from graspd.core.camera import CameraIntrinsics
from graspd.models.process_settings import configure_process
from graspd.server.config import SERVER_LIMITS, parse_config
from graspd.server.main import GraspServer
from graspd.server.requests import decode_request


def load_frame(data: Path) -> tuple[np.ndarray, CameraIntrinsics]:
    if (data / "dataset.json").is_file():
        from graspd.datasets.dataset_format import FrameRecord, frame_path

        record = FrameRecord.load(frame_path(data, 0, 0))
        return record.depth_m.astype(np.float32), record.intrinsics
    from graspd.sim_client.demo import demo_observation

    scene, observation = demo_observation(8, seed=0)
    scene.close()
    return observation.depth, observation.intrinsics


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_model_arguments(parser)
    add_frame_argument(parser)
    add_runs_argument(parser, default=20)
    add_threads_argument(parser)
    parser.add_argument("--balanced", action="store_true", help="GBS over the segmenter")
    args = parser.parse_args()

    depth, intrinsics = load_frame(args.data)
    request = pb.DetectGraspsRequest(depth_image=wire.depth_to_proto(depth, intrinsics),
                                     balanced_sampling=args.balanced)
    valid = int((depth > 0).sum())
    print(f"input: {intrinsics.width} x {intrinsics.height} depth image, {valid} valid pixels; "
          f"{args.threads} torch threads, balanced={args.balanced}")

    configure_process()  # what grasp-server's main does first
    flags = [*model_flags(args), "--host", "127.0.0.1",
             "--port", str(free_port()), "--metrics-port", "0", "--torch-threads", str(args.threads),
             "--max-concurrency", "1", "--max-queue", "16", "--shutdown-delay", "0"]
    server = GraspServer(parse_config(flags))
    server.start()
    engine, gripper = server.engine, server.engine.detector.collision.gripper

    def in_process() -> float:
        start = time.perf_counter()
        engine.detect(decode_request(request, SERVER_LIMITS, gripper), lambda: None, lambda: True)
        return time.perf_counter() - start

    try:
        with GraspClient(f"127.0.0.1:{server.port}", timeout=120.0) as client:
            def through_grpc() -> float:
                start = time.perf_counter()
                client.detect(request)
                return time.perf_counter() - start

            through_grpc()  # connect
            local, remote = [], []
            for _ in range(args.runs):
                local.append(in_process())
                remote.append(through_grpc())
            lo, rpc = statistics.median(local), statistics.median(remote)
            print(f"latency, median of {args.runs}: in process {1e3 * lo:.1f} ms, "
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
    finally:
        server.stop()


if __name__ == "__main__":
    main()
