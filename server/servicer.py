"""graspd.v1.GraspDetector over gRPC: decode, run the engine, encode, and count it all.

Status codes: INVALID_ARGUMENT for malformed input (the message names the field),
RESOURCE_EXHAUSTED when every slot and queue place is busy, DEADLINE_EXCEEDED / CANCELLED
when the client gave up (the detection stops at the next stage), UNAVAILABLE while warming
up, INTERNAL for a bug (logged with its traceback; the server keeps serving).
"""

from __future__ import annotations

import hmac
import json
import logging
import threading
import time

import grpc

from graspd.client import wire
from graspd.client.gripper import GripperSpec
from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.client.proto.graspd.v1 import graspd_pb2_grpc as pb_grpc
from graspd.server.engine import CancelledError, DetectionEngine, OverloadedError
from graspd.server.metrics import ServerMetrics
from graspd.server.requests import InputLimits, decode_request

LOG = logging.getLogger("graspd.server")
SERVER_VERSION = "0.1.0"


class GraspDetectorServicer(pb_grpc.GraspDetectorServicer):
    def __init__(self, engine: DetectionEngine, limits: InputLimits, metrics: ServerMetrics) -> None:
        self.engine = engine
        self.limits = limits
        self.metrics = metrics
        self.gripper: GripperSpec = engine.detector.collision.gripper
        self.ready = threading.Event()  # set after the warm-up
        self._grasp_model = next(m for m in engine.models if m.kind == "grasp")

    def DetectGrasps(self, request: pb.DetectGraspsRequest, context: grpc.ServicerContext):  # noqa: N802
        with self._observed("DetectGrasps", context), _InFlight(self.metrics):
            if not self.ready.is_set():
                context.abort(grpc.StatusCode.UNAVAILABLE, "the models are still warming up")
            try:
                detect_input = decode_request(request, self.limits, self.gripper)
            except ValueError as err:
                context.abort(grpc.StatusCode.INVALID_ARGUMENT, str(err))
            self.metrics.input_points.observe(detect_input.input_points)
            start = time.perf_counter()
            try:
                result = self.engine.detect(detect_input, context.time_remaining, context.is_active)
            except OverloadedError as err:
                context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED, str(err))
            except CancelledError as err:
                code = grpc.StatusCode.DEADLINE_EXCEEDED if err.deadline else grpc.StatusCode.CANCELLED
                context.abort(code, str(err))
            except ValueError as err:  # options the detector rejects (e.g. GBS with no objects)
                context.abort(grpc.StatusCode.INVALID_ARGUMENT, str(err))
            timings = dict(result.timings_ms)
            timings["total"] = 1e3 * (time.perf_counter() - start)
            for stage, ms in timings.items():
                self.metrics.stage_latency.labels(stage).observe(ms / 1e3)
            self.metrics.grasps_returned.observe(len(result.grasps))
            return pb.DetectGraspsResponse(
                grasps=wire.grasps_to_proto(result.grasps), frame_id=result.frame_id,
                model_name=self._grasp_model.name, model_version=self._grasp_model.version,
                timings_ms=timings, request_id=request.request_id)

    def GetModelInfo(self, request: pb.GetModelInfoRequest, context: grpc.ServicerContext):  # noqa: N802
        with self._observed("GetModelInfo", context):
            g = self.gripper
            return pb.ModelInfo(
                models=[pb.ModelDescription(name=m.name, version=m.version, kind=m.kind,
                                            config_json=json.dumps(m.config, sort_keys=True))
                        for m in self.engine.models],
                gripper=pb.GripperSpec(name=g.name, max_width=g.max_width, height=g.height,
                                       finger_width=g.finger_width, depth_base=g.depth_base,
                                       finger_length=g.finger_length, approach_distance=g.approach_distance),
                limits=self.limits.to_proto(), server_version=SERVER_VERSION)

    def _observed(self, rpc: str, context: grpc.ServicerContext) -> _Observed:
        return _Observed(self.metrics, rpc, context)


class _Observed:
    """Counts the RPC by its final status code and times it; turns an unexpected exception
    into INTERNAL (logged) instead of a dropped connection."""

    def __init__(self, metrics: ServerMetrics, rpc: str, context: grpc.ServicerContext) -> None:
        self.metrics, self.rpc, self.context = metrics, rpc, context

    def __enter__(self) -> _Observed:
        self.start = time.perf_counter()
        return self

    def __exit__(self, kind, err, tb) -> None:
        unexpected = err is not None and self.context.code() is None  # not an abort: a bug
        code = grpc.StatusCode.INTERNAL if unexpected else (self.context.code() or grpc.StatusCode.OK)
        self.metrics.requests.labels(self.rpc, code.name).inc()
        self.metrics.latency.labels(self.rpc).observe(time.perf_counter() - self.start)
        if unexpected:
            LOG.error("%s failed", self.rpc, exc_info=(kind, err, tb))
            self.context.abort(code, f"internal error: {type(err).__name__}: {err}")


class _InFlight:
    def __init__(self, metrics: ServerMetrics) -> None:
        self.gauge = metrics.in_flight

    def __enter__(self) -> None:
        self.gauge.inc()

    def __exit__(self, *exc) -> None:
        self.gauge.dec()


class TokenAuthInterceptor(grpc.ServerInterceptor):
    """Requires ``authorization: Bearer <token>`` on every RPC except the health service
    (Kubernetes' gRPC probes cannot send headers)."""

    def __init__(self, token: str, metrics: ServerMetrics) -> None:
        self._expected = f"Bearer {token}".encode()
        self.metrics = metrics

    def intercept_service(self, continuation, handler_call_details):
        method = handler_call_details.method
        handler = continuation(handler_call_details)
        if handler is None or method.startswith("/grpc.health.v1.Health/"):
            return handler
        sent = dict(handler_call_details.invocation_metadata or ()).get("authorization", "")
        if hmac.compare_digest(sent.encode(), self._expected):
            return handler
        rpc, metrics = method.rsplit("/", 1)[-1], self.metrics

        def deny(request, context):
            metrics.requests.labels(rpc, grpc.StatusCode.UNAUTHENTICATED.name).inc()
            context.abort(grpc.StatusCode.UNAUTHENTICATED, "missing or wrong bearer token")

        serializers = {"request_deserializer": handler.request_deserializer,
                       "response_serializer": handler.response_serializer}
        if handler.unary_unary:
            return grpc.unary_unary_rpc_method_handler(deny, **serializers)
        if handler.unary_stream:
            return grpc.unary_stream_rpc_method_handler(deny, **serializers)
        if handler.stream_unary:
            return grpc.stream_unary_rpc_method_handler(deny, **serializers)
        return grpc.stream_stream_rpc_method_handler(deny, **serializers)  # e.g. reflection
