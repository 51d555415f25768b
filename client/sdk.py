"""The graspd client SDK: one gRPC channel to a graspd server, numpy in, GraspSet out.

Needs numpy, grpcio, protobuf and grpcio-health-checking only. Inputs are in the
OpenCV camera frame, metres; the returned grasps are in ``Detection.frame_id``: "camera",
or "world" when the request carried camera_to_world (protos/graspd/v1/graspd.proto).

    with GraspClient("localhost:50051") as client:
        detection = client.detect_points(points, top_k=10)
        best = detection.grasps[0]
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import grpc
import numpy as np
from grpc_health.v1 import health_pb2, health_pb2_grpc

from graspd.client import wire
from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.client.proto.graspd.v1 import graspd_pb2_grpc as pb_grpc
from graspd.client.segments import Segment
from graspd.core.camera import CameraIntrinsics
from graspd.core.grasp_set import GraspSet

DEFAULT_TARGET = "localhost:50051"
DEFAULT_MAX_MESSAGE_BYTES = 64 * 1024 * 1024  # a 640 x 480 float32 cloud is 3.7 MB; leave room
MAX_RETRIES = 4  # gRPC caps a retry policy at 5 attempts
LOAD_BALANCING_POLICIES = ("pick_first", "round_robin")
RETRIED_SERVICES = ("graspd.v1.GraspDetector", "grpc.health.v1.Health")
WAIT_BACKOFF_S = (0.1, 1.0)  # wait_for_server: first and longest pause between attempts
# A timeout this long (~32 years) or longer is sent as no deadline: grpc counts a deadline in
# int64 nanoseconds since the epoch, and one past 2262 overflows into an expired one.
NO_DEADLINE_S = 1e9

__all__ = ["DEFAULT_TARGET", "Detection", "GraspClient", "GraspdError", "service_config"]


class GraspdError(RuntimeError):
    """A failed call: the gRPC status code and the server's message (which names the field)."""

    def __init__(self, code: grpc.StatusCode, details: str) -> None:
        self.code = code
        self.details = details
        super().__init__(f"{code.name}: {' '.join(details.split())}")

    @classmethod
    def from_rpc_error(cls, err: grpc.RpcError) -> GraspdError:
        # Every RpcError raised by a unary call is also a grpc.Call carrying code() and details().
        return cls(err.code(), err.details() or "")


class ConnectionSettingError(ValueError):
    """A GraspClient argument that cannot make a channel; ``field`` names the argument (the CLI
    maps it to its flag) and ``reason`` says why."""

    def __init__(self, field: str, reason: str) -> None:
        self.field, self.reason = field, reason
        super().__init__(f"{field}: {reason}")


def checked_timeout(timeout: float, field: str = "timeout") -> float:
    """``timeout`` seconds if it is a number > 0 (inf and anything >= NO_DEADLINE_S: no
    deadline); else a ValueError naming ``field``."""
    try:
        seconds = float(timeout)
    except (TypeError, ValueError):
        seconds = math.nan
    if not seconds > 0:  # NaN fails the comparison
        raise ValueError(f"{field}: must be a number of seconds > 0, got {timeout!r}")
    return seconds


def _checked_token(token: str) -> str:
    # gRPC sends metadata as HTTP/2 header text: visible ASCII and spaces only (RFC 9113 8.2.1).
    if not token.isascii() or not token.isprintable():
        raise ConnectionSettingError("token", "may hold only printable ASCII characters (a header "
                                              "value cannot carry a newline or control character)")
    return token


def _read_pem(field: str, path: str | Path) -> bytes:
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise ConnectionSettingError(field, f"{path}: no such file") from None
    except IsADirectoryError:
        raise ConnectionSettingError(field, f"{path}: a folder, not a PEM file") from None


@dataclass(frozen=True)
class Detection:
    """One DetectGrasps response.

    grasps: ranked best first, positions in metres in ``frame_id`` ("camera" or "world").
    timings_ms: server stage durations in milliseconds, e.g. "inference", "total".
    objects: the segmented objects (asked for with ``return_objects``), in ``frame_id``.
    """

    grasps: GraspSet
    frame_id: str
    model_name: str
    model_version: str
    timings_ms: dict[str, float]
    request_id: str
    objects: tuple[Segment, ...] = ()

    @classmethod
    def from_proto(cls, response: pb.DetectGraspsResponse) -> Detection:
        return cls(grasps=wire.grasps_from_proto(response.grasps), frame_id=response.frame_id,
                   model_name=response.model_name, model_version=response.model_version,
                   timings_ms=dict(response.timings_ms), request_id=response.request_id,
                   objects=wire.segments_from_proto(response.objects))

    def to_json_dict(self) -> dict[str, Any]:
        """Plain JSON types; lengths in metres, rotation row-major (columns: approach, closing, z)."""
        g = self.grasps
        columns = (g.scores, g.widths, g.heights, g.depths, g.translations, g.quaternions_xyzw,
                   g.rotations, g.approaches, g.object_ids)
        keys = ("score", "width", "height", "depth", "position", "quaternion_xyzw", "rotation", "approach",
                "object_id")
        rows = zip(*(c.tolist() for c in columns), strict=True)
        return {"grasps": [dict(zip(keys, row, strict=True)) for row in rows],
                "model": {"name": self.model_name, "version": self.model_version},
                "timing_ms": dict(self.timings_ms), "frame_id": self.frame_id, "request_id": self.request_id}


def service_config(retries: int = MAX_RETRIES, load_balancing: str = "pick_first") -> str:
    """The channel's service config JSON: retry UNAVAILABLE with backoff, and the LB policy.

    Only UNAVAILABLE is retried: the call never reached a server, and detection is
    idempotent anyway. round_robin spreads calls over every resolved address (an
    ``ipv4:a,b`` list or a headless Kubernetes ``dns:///`` name).
    """
    if not 0 <= retries <= MAX_RETRIES:
        raise ValueError(f"retries must lie in 0..{MAX_RETRIES}, got {retries}")
    if load_balancing not in LOAD_BALANCING_POLICIES:
        raise ValueError(f"load_balancing must be one of {LOAD_BALANCING_POLICIES}, got {load_balancing!r}")
    method: dict[str, Any] = {"name": [{"service": s} for s in RETRIED_SERVICES]}
    if retries:  # a retryPolicy with maxAttempts < 2 makes gRPC reject the whole config
        method["retryPolicy"] = {"maxAttempts": retries + 1, "initialBackoff": "0.1s", "maxBackoff": "1s",
                                 "backoffMultiplier": 2, "retryableStatusCodes": ["UNAVAILABLE"]}
    return json.dumps({"methodConfig": [method], "loadBalancingConfig": [{load_balancing: {}}]})


class GraspClient:
    """A channel to one graspd server (or several, with load_balancing="round_robin").

    target: a gRPC target, e.g. "host:50051", "ipv4:10.0.0.1:50051,10.0.0.2:50051",
    "dns:///graspd.default.svc.cluster.local:50051".
    timeout: the default deadline of each call, seconds (retries included); > 0, inf = none.
    tls: False = plaintext, True = TLS with the system roots, a path = TLS trusting that PEM root.
    client_cert, client_key: PEM files of this client's certificate and key, for a server that
    requires client certificates (mutual TLS; needs tls).
    token: sent as "authorization: Bearer <token>" on every call.
    retries: extra attempts on UNAVAILABLE (0..4), by gRPC's retry policy (about 1.5 s in all).
    wait_for_server: instead of failing with UNAVAILABLE, each call waits until its deadline for
    a server that is down, restarting, warming up or draining (a robot cell whose server may
    be redeployed under it); without it a call to a down server fails within ~1.5 s.
    """

    def __init__(self, target: str = DEFAULT_TARGET, *, timeout: float = 30.0, tls: bool | str | Path = False,
                 client_cert: str | Path | None = None, client_key: str | Path | None = None,
                 token: str | None = None, retries: int = MAX_RETRIES, load_balancing: str = "pick_first",
                 wait_for_server: bool = False, max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES) -> None:
        if client_cert is not None and client_key is None:
            raise ConnectionSettingError("client_cert", "needs the client key too")
        if client_key is not None and client_cert is None:
            raise ConnectionSettingError("client_key", "needs the client certificate too")
        if client_cert is not None and tls is False:
            raise ConnectionSettingError("client_cert", "a client certificate needs TLS")
        try:
            timeout = checked_timeout(timeout)
        except ValueError as err:
            raise ConnectionSettingError("timeout", str(err).removeprefix("timeout: ")) from None
        if token:
            token = _checked_token(token)
        options = [("grpc.service_config", service_config(retries, load_balancing)),
                   ("grpc.enable_retries", 1),
                   ("grpc.max_send_message_length", max_message_bytes),
                   ("grpc.max_receive_message_length", max_message_bytes)]
        if tls is False:
            self._channel = grpc.insecure_channel(target, options=options)
        else:
            roots = None if tls is True else _read_pem("tls", tls)
            key, chain = ((None, None) if client_cert is None
                          else (_read_pem("client_key", client_key), _read_pem("client_cert", client_cert)))
            self._channel = grpc.secure_channel(target, grpc.ssl_channel_credentials(roots, key, chain),
                                                options=options)
        self.target = target
        self.timeout = timeout
        self.wait_for_server = wait_for_server
        self._metadata = (("authorization", f"Bearer {token}"),) if token else ()
        self._stub = pb_grpc.GraspDetectorStub(self._channel)

    def __enter__(self) -> GraspClient:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        self._channel.close()

    # -- calls -----------------------------------------------------------------------------
    def detect_points(self, points: np.ndarray, rgb: np.ndarray | None = None, *, top_k: int = 0,
                      min_score: float = 0.0, max_width: float = 0.0, collision: bool = True,
                      balanced: bool = False, workspace: np.ndarray | None = None,
                      camera_to_world: np.ndarray | None = None, request_id: str = "",
                      num_seeds: int = 0, grasps_per_seed: int = 0, return_objects: bool = False,
                      timeout: float | None = None) -> Detection:
        """Grasps in a point cloud.

        points: (N, 3) camera-frame metres, finite; rgb: optional (N, 3) uint8.
        top_k: most grasps returned (0 = server default); min_score: drop grasps below it;
        max_width: your gripper's stroke, metres (0 = the server gripper's): wider grasps are
        dropped, those that fit once GSNet's 20% width margin gives way come clamped to it;
        collision: run the server's
        collision check; balanced: graspable balance sampling of seeds;
        workspace: (2, 3) camera-frame box (rows min, max), metres; points outside are dropped;
        camera_to_world: 4x4 world <- camera; the grasps then come back in the world frame.
        num_seeds: seed points the network samples (0 = the server's default,
        model_info().limits.default_num_seeds); more find better grasps and take longer (at
        most model_info().limits.max_seeds); grasps_per_seed: in-plane
        angles per seed, 45 degrees apart (0 = the server's default, 1 = one a seed; at most
        model_info().limits.max_grasps_per_seed); return_objects: the server segments the
        scene and returns ``Detection.objects`` (each grasp's object_id names one).
        """
        request = self._request(top_k, min_score, max_width, collision, balanced, workspace,
                                camera_to_world, request_id, num_seeds, grasps_per_seed, return_objects)
        request.point_cloud.CopyFrom(wire.points_to_proto(points, rgb))
        return self.detect(request, timeout=timeout)

    def detect_depth(self, depth: np.ndarray, intrinsics: CameraIntrinsics, *,
                     depth_scale: float = wire.DEFAULT_DEPTH_SCALE, instance_mask: np.ndarray | None = None,
                     keep_instance_ids: Iterable[int] = (), top_k: int = 0, min_score: float = 0.0,
                     max_width: float = 0.0, collision: bool = True, balanced: bool = False,
                     workspace: np.ndarray | None = None, camera_to_world: np.ndarray | None = None,
                     request_id: str = "", num_seeds: int = 0, grasps_per_seed: int = 0,
                     return_objects: bool = False, timeout: float | None = None) -> Detection:
        """Grasps in a depth image, back-projected by the server.

        depth: (H, W) uint16 raw (``depth_scale`` units per metre) or float32 metres along z,
        0 = no return; instance_mask: optional (H, W) ids 0..255, 0 = background;
        keep_instance_ids: only return grasps on these instances. Other options: detect_points.
        """
        request = self._request(top_k, min_score, max_width, collision, balanced, workspace,
                                camera_to_world, request_id, num_seeds, grasps_per_seed, return_objects)
        request.depth_image.CopyFrom(wire.depth_to_proto(depth, intrinsics, depth_scale))
        if instance_mask is not None:
            request.instance_mask = wire.mask_to_proto(instance_mask)
        request.keep_instance_ids.extend(int(i) for i in keep_instance_ids)
        return self.detect(request, timeout=timeout)

    def detect(self, request: pb.DetectGraspsRequest, *, timeout: float | None = None) -> Detection:
        """Send a prepared request as is, without local validation."""
        response = self._call(self._stub.DetectGrasps, request, timeout)
        try:
            return Detection.from_proto(response)
        except ValueError as err:  # a server that answers what this SDK cannot read
            raise GraspdError(grpc.StatusCode.INTERNAL, f"unreadable response from the server: {err}") \
                from err

    def model_info(self, *, timeout: float | None = None) -> pb.ModelInfo:
        """The loaded models, the gripper (metres) and the input limits."""
        return self._call(self._stub.GetModelInfo, pb.GetModelInfoRequest(), timeout)

    def health(self, service: str = "", *, timeout: float | None = None) -> str:
        """The standard grpc.health.v1 status name of ``service`` ("" = the whole server): "SERVING", ..."""
        stub = health_pb2_grpc.HealthStub(self._channel)
        response = self._call(stub.Check, health_pb2.HealthCheckRequest(service=service), timeout)
        return health_pb2.HealthCheckResponse.ServingStatus.Name(response.status)

    # -- helpers ---------------------------------------------------------------------------
    def _call(self, method: grpc.UnaryUnaryMultiCallable, request: Any, timeout: float | None) -> Any:
        deadline = time.monotonic() + (self.timeout if timeout is None else checked_timeout(timeout))
        pause = WAIT_BACKOFF_S[0]
        while True:
            left = deadline - time.monotonic()
            try:
                return method(request, timeout=None if left >= NO_DEADLINE_S else max(left, 0.0),
                              metadata=self._metadata, wait_for_ready=self.wait_for_server or None)
            except grpc.RpcError as err:
                error = GraspdError.from_rpc_error(err)
            # wait_for_ready covers a server that is not there; a warming up or draining one
            # answers UNAVAILABLE itself, and gRPC's retry policy gives up after ~1.5 s.
            if not (self.wait_for_server and error.code is grpc.StatusCode.UNAVAILABLE
                    and deadline - time.monotonic() > pause):
                raise error
            time.sleep(pause)
            pause = min(2 * pause, WAIT_BACKOFF_S[1])

    @staticmethod
    def _request(top_k: int, min_score: float, max_width: float, collision: bool, balanced: bool,
                 workspace: np.ndarray | None, camera_to_world: np.ndarray | None,
                 request_id: str, num_seeds: int, grasps_per_seed: int,
                 return_objects: bool) -> pb.DetectGraspsRequest:
        request = pb.DetectGraspsRequest(max_grasps=top_k, min_score=min_score, max_gripper_width=max_width,
                                         disable_collision_detection=not collision,
                                         balanced_sampling=balanced, request_id=request_id,
                                         num_seeds=num_seeds, grasps_per_seed=grasps_per_seed,
                                         return_objects=return_objects)
        if workspace is not None:
            request.workspace.CopyFrom(wire.box_to_proto(workspace))
        if camera_to_world is not None:
            request.camera_to_world.CopyFrom(wire.pose_to_proto(camera_to_world))
        return request
