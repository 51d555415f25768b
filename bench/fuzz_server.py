"""A fuzz campaign against a real grasp-server: hostile, mutated and malformed requests.

    python bench/fuzz_server.py [--requests 10000] [--seed 0] [--checkpoint PT]
                                [--segmentation PT|plane-dbscan] [--log FILE]

Starts grasp-server (the shipped model unless told) and sends ``--requests`` calls, drawn
from a seeded generator:
- mutated valid requests: one field at a time set to NaN / inf / huge / negative / empty /
  a wrong byte length / the other encoding's size; oversize clouds and images; absurd
  intrinsics; degenerate poses and workspace boxes; 0 and 1 points, all points identical, a
  plane only; options at and beyond their limits;
- valid requests (small clouds and depth images, GBS on and off), to see answers keep coming;
- bytes that are not a request: random, truncated and bit-flipped encodings (sent raw);
- traffic that is not gRPC: an HTTP/1.1 request and garbage on the port (per 500 calls);
- per 500 calls too: 20 calls that send headers and never a message (health must still
  answer), a 17 MB message (grpc refuses it for its size), a call without a deadline, and a
  640 x 480 depth image with fx = 1 (a 64 x 48 m plane).
Pass: no crash, no hang (every call answered within its 60 s deadline), every reply OK,
INVALID_ARGUMENT or RESOURCE_EXHAUSTED, every INVALID_ARGUMENT message starting with a field
path, health SERVING after every 100 calls, and the server's RSS at the end within 5 % of
its RSS after the first 500 calls and their probes (warm: every kind of call has run once, so
the allocator holds the working set of the largest). Prints the counts by status code and
kind, and the RSS after every 500 calls. The allocator's high-water mark settles within the
first ~1,500 calls (docs/RELIABILITY.md), so the growth check means something on campaigns of
several thousand; a 1,000-call run can fail it (447 -> 510 MB on one).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import re
import socket
import sys
import time
from pathlib import Path

import grpc
import numpy as np
from grpc_health.v1 import health_pb2, health_pb2_grpc
from hostile_probes import OWN_CONNECTION, IdleCalls  # bench/, beside this script
from server_args import add_model_arguments, model_flags  # bench/, beside this script
from soak_server import process_stats  # bench/, beside this script

from graspd.client import wire
from graspd.client.local_server import LocalServer
from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.client.proto.graspd.v1 import graspd_pb2_grpc as pb_grpc
from graspd.client.sdk import GraspClient, GraspdError
from graspd.core.camera import CameraIntrinsics

INTRINSICS = CameraIntrinsics(160, 120, 154.0, 154.0, 80.0, 60.0)
ALLOWED = {"OK", "INVALID_ARGUMENT", "RESOURCE_EXHAUSTED"}
FIELD_PATH = re.compile(r"^[a-z_]+(\.[a-z_]+)*: ")  # "depth_image.intrinsics.fx: ..."
HOSTILE_FLOATS = (float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 1e-308, 1e-40, -1.0, 0.0, 3.4e38)
CALL_TIMEOUT_S = 60.0
WARM_CALLS = 500  # RSS after this many calls (and the probes of the first 500) is the growth check's baseline


def table_cloud(rng: np.random.Generator, n: int = 3000) -> np.ndarray:
    table = np.c_[rng.uniform(-0.25, 0.25, (n, 2)), np.full(n, 0.6)]
    box = rng.uniform((-0.04, -0.03, 0.54), (0.04, 0.03, 0.6), (n // 3, 3))
    return np.concatenate([table, box]).astype(np.float32)


def box_depth(rng: np.random.Generator) -> np.ndarray:
    depth = np.full(INTRINSICS.shape, 0.6, dtype=np.float32)
    r, c = rng.integers(20, 80), rng.integers(20, 120)
    depth[r:r + 30, c:c + 30] = 0.56
    return depth


def valid_request(rng: np.random.Generator) -> pb.DetectGraspsRequest:
    if rng.random() < 0.5:
        request = pb.DetectGraspsRequest(point_cloud=wire.points_to_proto(table_cloud(rng)))
    else:
        request = pb.DetectGraspsRequest(depth_image=wire.depth_to_proto(box_depth(rng), INTRINSICS))
    request.balanced_sampling = bool(rng.random() < 0.3)
    request.max_grasps = int(rng.integers(0, 50))
    return request


def mutated_request(rng: np.random.Generator) -> tuple[str, pb.DetectGraspsRequest]:
    """(what was mutated, the request)."""
    request = valid_request(rng)
    bad = float(rng.choice(HOSTILE_FLOATS))
    kind = str(rng.choice(sorted(MUTATIONS)))
    with np.errstate(over="ignore"):  # a hostile float beyond float32's range is meant to arrive as inf
        MUTATIONS[kind](request, rng, bad)
    return kind, request


def _cloud(request, points) -> None:
    request.point_cloud.CopyFrom(pb.PointCloud(num_points=len(points),
                                               xyz=np.asarray(points, "<f4").tobytes()))


def _depth_field(request, rng, bad) -> None:
    if request.WhichOneof("input") != "depth_image":
        request.depth_image.CopyFrom(wire.depth_to_proto(box_depth(rng), INTRINSICS))
    image = request.depth_image
    choice = rng.integers(7)
    if choice == 0:
        setattr(image.intrinsics, str(rng.choice(["fx", "fy", "cx", "cy"])), bad)
    elif choice == 1:
        image.width, image.height = int(rng.integers(0, 5000)), int(rng.integers(0, 5000))
    elif choice == 2:
        image.data = image.data[: int(rng.integers(0, len(image.data)))]
    elif choice == 3:
        image.encoding = pb.DepthImage.UINT16  # float32 bytes under the uint16 label: twice the size
        image.depth_scale = bad
    elif choice == 4:
        depth = np.frombuffer(image.data, "<f4").copy()
        depth[rng.integers(0, len(depth), 50)] = bad
        image.data = depth.tobytes()
    elif choice == 5:
        image.ClearField("intrinsics")
    else:
        request.instance_mask = bytes(rng.integers(0, 255, int(rng.integers(0, 30000)), dtype=np.uint8))


MUTATIONS = {
    "cloud value": lambda r, rng, bad: _cloud(r, np.where(rng.random((3000, 3)) < 0.001, bad,
                                                             table_cloud(rng)[:3000])),
    "cloud length": lambda r, rng, bad: r.point_cloud.CopyFrom(pb.PointCloud(
        num_points=int(rng.integers(0, 2_000_000)), xyz=bytes(int(rng.integers(0, 40_000))))),
    "cloud rgb": lambda r, rng, bad: (_cloud(r, table_cloud(rng)),
                                      setattr(r.point_cloud, "rgb", bytes(int(rng.integers(1, 9000))))),
    "one point": lambda r, rng, bad: _cloud(r, table_cloud(rng)[:1]),
    "zero points": lambda r, rng, bad: r.point_cloud.CopyFrom(pb.PointCloud(num_points=0)),
    "identical points": lambda r, rng, bad: _cloud(r, np.tile([[0.0, 0.0, 0.6]], (5000, 1))),
    "plane only": lambda r, rng, bad: _cloud(r, table_cloud(rng)[:3000]),
    "far points": lambda r, rng, bad: _cloud(r, table_cloud(rng) * np.float32(rng.choice([100, 1e4, 1e30]))),
    "oversize cloud": lambda r, rng, bad: _cloud(r, np.zeros((1_000_001, 3), np.float32)),
    "depth": _depth_field,
    "oversize image": lambda r, rng, bad: r.depth_image.CopyFrom(pb.DepthImage(
        width=4000, height=4000, data=b"", intrinsics=pb.Intrinsics(fx=500, fy=500, cx=10, cy=10))),
    "pose": lambda r, rng, bad: r.camera_to_world.CopyFrom(pb.Pose(
        position=pb.Vec3(x=bad, y=rng.normal(), z=rng.normal()),
        orientation=pb.Quaternion(x=float(rng.choice([0.0, bad])), w=float(rng.choice([0.0, 1.0]))))),
    "workspace": lambda r, rng, bad: r.workspace.CopyFrom(pb.Box(
        min=pb.Vec3(x=bad, y=-1, z=float(rng.normal())), max=pb.Vec3(x=float(rng.normal()), y=bad, z=1))),
    "options": lambda r, rng, bad: (setattr(r, "max_grasps", int(rng.integers(0, 2**32))),
                                    setattr(r, "num_seeds", int(rng.integers(0, 10_000))),
                                    setattr(r, "min_score", bad), setattr(r, "max_gripper_width", bad)),
    "keep ids": lambda r, rng, bad: r.keep_instance_ids.extend(rng.integers(-2**31, 2**31, 20).tolist()),
    "request id": lambda r, rng, bad: setattr(r, "request_id", "".join(
        rng.choice(["x", "\n", "\r", "\x1b[31m", " ", "\u00e9"], int(rng.integers(0, 100_000))))),
}


def raw_payload(rng: np.random.Generator) -> tuple[str, bytes]:
    data = valid_request(rng).SerializeToString()
    choice = rng.integers(3)
    if choice == 0:
        return "random bytes", bytes(rng.integers(0, 256, int(rng.integers(1, 4096)), dtype=np.uint8))
    if choice == 1:
        return "truncated", data[: int(rng.integers(0, len(data)))]
    flipped = bytearray(data)
    for i in rng.integers(0, len(flipped), int(rng.integers(1, 20))):
        flipped[i] ^= 1 << int(rng.integers(8))
    return "bit flips", bytes(flipped)


def not_grpc(port: int, rng: np.random.Generator) -> None:
    """An HTTP/1.1 request or garbage to the gRPC port; the server just closes it."""
    payload = b"GET / HTTP/1.1\r\nHost: x\r\nContent-Type: text/plain\r\n\r\n" if rng.random() < 0.5 \
        else bytes(rng.integers(0, 256, 2048, dtype=np.uint8))
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(payload)
        with contextlib.suppress(OSError):
            s.recv(1024)


def hostile_probes(server: LocalServer, stub: pb_grpc.GraspDetectorStub,
                   rng: np.random.Generator) -> dict[str, str]:
    """The per-500-calls probes: (probe, status code) of each."""
    idle = IdleCalls(server.target, "/grpc.health.v1.Health/Check", 20)
    try:
        codes = {"health beside idle calls": health_code(server.target)}
    finally:
        idle.release()
    huge = pb.DetectGraspsRequest(point_cloud=pb.PointCloud(num_points=1_500_000, xyz=bytes(18_000_000)))
    wide = pb.DetectGraspsRequest(depth_image=wire.depth_to_proto(
        np.full((480, 640), 0.1, np.float32), CameraIntrinsics(640, 480, 1.0, 1.0, 320.0, 240.0)))
    probes = (("17 MB message", huge, CALL_TIMEOUT_S), ("no deadline", valid_request(rng), None),
              ("64 x 48 m plane", wide, CALL_TIMEOUT_S))
    for name, request, timeout in probes:
        try:
            stub.DetectGrasps(request, timeout=timeout)
            codes[name] = "OK"
        except grpc.RpcError as err:
            codes[name] = err.code().name
    return codes


def health_code(target: str) -> str:
    channel = grpc.insecure_channel(target, options=[OWN_CONNECTION])
    try:
        reply = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(), timeout=2.0)
        return health_pb2.HealthCheckResponse.ServingStatus.Name(reply.status)
    except grpc.RpcError as err:
        return err.code().name
    finally:
        channel.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--requests", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    add_model_arguments(parser)
    parser.add_argument("--log", type=Path, default=Path("runs/fuzz-server.log"))
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    args.log.parent.mkdir(parents=True, exist_ok=True)
    flags = [*model_flags(args), "--max-queue", "32"]
    counts: collections.Counter[tuple[str, str]] = collections.Counter()
    failures: list[str] = []
    start = time.perf_counter()
    with LocalServer(flags, log=args.log) as server:
        server.wait_serving()
        channel = grpc.insecure_channel(server.target, options=[("grpc.max_send_message_length", 64 << 20)])
        stub = pb_grpc.GraspDetectorStub(channel)
        raw = channel.unary_unary("/graspd.v1.GraspDetector/DetectGrasps")  # bytes in, bytes out
        health = GraspClient(server.target, timeout=10.0)
        warm_rss = None
        rss_trace: list[tuple[int, float]] = []  # (calls so far, server RSS in MB) after every 500 calls
        for i in range(args.requests):
            draw = rng.random()
            try:
                if draw < 0.15:
                    kind = "valid"
                    stub.DetectGrasps(valid_request(rng), timeout=CALL_TIMEOUT_S)
                elif draw < 0.30:
                    kind, payload = raw_payload(rng)
                    raw(payload, timeout=CALL_TIMEOUT_S)
                else:
                    kind, request = mutated_request(rng)
                    stub.DetectGrasps(request, timeout=CALL_TIMEOUT_S)
                code, details = "OK", ""
            except grpc.RpcError as err:
                code, details = err.code().name, err.details() or ""
            counts[(kind, code)] += 1
            if code not in ALLOWED:
                failures.append(f"call {i} ({kind}): {code}: {details[:200]}")
            elif code == "INVALID_ARGUMENT" and not FIELD_PATH.match(details):
                failures.append(f"call {i} ({kind}): message names no field: {details[:200]}")
            if i % 500 == 499:
                not_grpc(server.port, rng)
                for probe, code in hostile_probes(server, stub, rng).items():
                    counts[(probe, code)] += 1
                    if code not in ({"SERVING"} if probe.startswith("health") else ALLOWED):
                        failures.append(f"after call {i}: {probe}: {code}")
            if i % 100 == 99:
                try:
                    if health.health() != "SERVING":
                        failures.append(f"after call {i}: health not SERVING")
                except GraspdError as err:
                    failures.append(f"after call {i}: health failed: {err}")
                if server.process.poll() is not None:
                    failures.append(f"after call {i}: the server exited with {server.process.returncode}")
                    break
            progress, warm = i % 500 == 499, i == min(WARM_CALLS, args.requests) - 1
            if progress or warm:  # one read of the RSS serves both
                rss = process_stats(server.process.pid)[0]
                if warm:
                    warm_rss = rss
            if progress:  # for a campaign cut short
                rss_trace.append((i + 1, rss))
                print(f"{i + 1} calls in {time.perf_counter() - start:.0f} s, {len(failures)} failures, "
                      f"server RSS {rss:.0f} MB", flush=True)
        end_rss = process_stats(server.process.pid)[0]
        health.close()
    wall = time.perf_counter() - start
    by_code = collections.Counter()
    for (_, code), n in counts.items():
        by_code[code] += n
    print(f"{sum(counts.values())} calls in {wall:.0f} s (seed {args.seed}); by status: "
          + ", ".join(f"{code} {n}" for code, n in by_code.most_common()))
    for kind in sorted({k for k, _ in counts}):
        row = {code: n for (k, code), n in counts.items() if k == kind}
        print(f"  {kind:<18} " + ", ".join(f"{code} {n}" for code, n in sorted(row.items())))
    growth = 100 * (end_rss / warm_rss - 1) if warm_rss else float("nan")
    print(f"server RSS: {warm_rss:.0f} MB after {min(WARM_CALLS, args.requests)} calls, {end_rss:.0f} MB "
          f"at the end ({growth:+.1f} %), most {max([end_rss, *(r for _, r in rss_trace)]):.0f} MB; "
          "after every 500 calls: " + " ".join(f"{r:.0f}" for _, r in rss_trace))
    if warm_rss and growth > 5:
        failures.append(f"RSS grew {growth:.1f} % (limit 5 %)")
    print(f"failures: {len(failures)}")
    for line in failures[:30]:
        print("  " + line)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
