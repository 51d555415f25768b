"""graspd.v1.GraspDetector over gRPC: parse, decode, run the engine, encode, and count it all.

Status codes come from one place, ``errors.status_of`` (server/errors.py): INVALID_ARGUMENT
for a malformed request (bytes that do not parse as the request message, or a field the
decoder refuses; the message names it), RESOURCE_EXHAUSTED when every slot and queue place
is busy, DEADLINE_EXCEEDED / CANCELLED when the client gave up (the detection stops at the
next stage), UNAVAILABLE while warming up, INTERNAL for a bug (the client sees only its
request id; the log has the traceback; the server keeps serving). Requests are parsed inside
the handler, not by grpc, so that bad bytes are the client's error and are counted.

The methods are coroutines on grpc.aio's event loop, registered as stream-unary so that each
decides before it reads its request: a call that sends headers and no message holds no
thread (health keeps answering), waits at most --request-read-timeout for it, and a
detection that would find every slot and queue place taken is refused before its message is
read or parsed. Parsing, decoding, detection and encoding run on request threads, one per
admitted request, off the loop.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import AsyncIterator, Callable
from concurrent.futures import ThreadPoolExecutor

import grpc
from google.protobuf.message import DecodeError, Message

from graspd.client import wire
from graspd.client.argtypes import package_version
from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.core.gripper import GripperSpec
from graspd.server.auth import BearerToken
from graspd.server.bounded_reads import ended_before_read, read_request
from graspd.server.engine import Admission, DetectionEngine
from graspd.server.errors import (
    InvalidInputError,
    NotReadyError,
    OverloadedError,
    status_of,
)
from graspd.server.metrics import ServerMetrics
from graspd.server.requests import InputLimits, decode_request

SERVER_VERSION = package_version()  # pyproject.toml's, from the installed metadata
SERVICE_NAME = pb.DESCRIPTOR.services_by_name["GraspDetector"].full_name


class GraspDetectorServicer:
    def __init__(self, engine: DetectionEngine, limits: InputLimits, metrics: ServerMetrics,
                 request_threads: int, read_timeout_s: float) -> None:
        """request_threads: as many as the engine admits requests (slots + queue places);
        read_timeout_s: how long a call may take to send its message."""
        self.engine = engine
        self.read_timeout_s = read_timeout_s
        self.limits = limits
        self.metrics = metrics
        self.gripper: GripperSpec = engine.detector.collision.gripper
        self.ready = threading.Event()  # set after the warm-up
        self.draining = threading.Event()  # set on SIGTERM: new detections go elsewhere
        self._grasp_model = next(m for m in engine.models if m.kind == "grasp")
        self._threads = ThreadPoolExecutor(request_threads, thread_name_prefix="graspd-request")

    def handler(self) -> grpc.GenericRpcHandler:
        """The service's methods for ``grpc.aio.Server.add_generic_rpc_handlers``."""
        methods = {
            "DetectGrasps": (pb.DetectGraspsRequest, pb.DetectGraspsResponse, self.detect_grasps, True),
            "GetModelInfo": (pb.GetModelInfoRequest, pb.ModelInfo, self.get_model_info, False)}
        return grpc.method_handlers_generic_handler(SERVICE_NAME, {
            rpc: grpc.stream_unary_rpc_method_handler(self._method(rpc, request_type, impl, detection),
                                                      response_serializer=response_type.SerializeToString)
            for rpc, (request_type, response_type, impl, detection) in methods.items()})

    def close(self) -> None:
        """Stop the request threads once the requests they hold end."""
        self._threads.shutdown(wait=True)

    def detect_grasps(self, request: pb.DetectGraspsRequest, context: RequestCall):
        with _InFlight(self.metrics):
            detect_input = decode_request(request, self.limits, self.gripper)
            self.metrics.input_points.observe(detect_input.input_points)
            start = time.perf_counter()
            result = self.engine.run(detect_input, context.time_remaining, context.is_active)
            timings = dict(result.timings_ms)
            timings["total"] = 1e3 * (time.perf_counter() - start)
            for stage, ms in timings.items():
                self.metrics.stage_latency.labels(stage).observe(ms / 1e3)
            self.metrics.grasps_returned.observe(len(result.grasps))
            return pb.DetectGraspsResponse(
                grasps=wire.grasps_to_proto(result.grasps), frame_id=result.frame_id,
                model_name=self._grasp_model.name, model_version=self._grasp_model.version,
                timings_ms=timings, request_id=request.request_id,
                objects=wire.segments_to_proto(result.objects))

    def get_model_info(self, request: pb.GetModelInfoRequest, context: RequestCall):
        g = self.gripper
        return pb.ModelInfo(
            models=[pb.ModelDescription(name=m.name, version=m.version, kind=m.kind,
                                        config_json=json.dumps(m.config, sort_keys=True))
                    for m in self.engine.models],
            gripper=pb.GripperSpec(name=g.name, max_width=g.max_width, height=g.height,
                                   finger_width=g.finger_width, depth_base=g.depth_base,
                                   finger_length=g.finger_length, approach_distance=g.approach_distance),
            limits=self.limits.to_proto(), server_version=SERVER_VERSION)

    def _method(self, rpc: str, request_type: type[Message],
                impl: Callable[[Message, RequestCall], Message], detection: bool):
        """``impl`` as a grpc.aio stream-unary behaviour: a detection is refused while warming
        up, draining or full before its message is read, and runs on a request thread once
        admitted; the outcome is counted by its final status code (``_serve``)."""

        async def behaviour(requests: AsyncIterator[bytes], context: grpc.aio.ServicerContext) -> Message:
            call = RequestCall(context)
            try:
                if detection:
                    self._refuse_unless_ready()
                raw = await read_request(requests, context, self.read_timeout_s)
                admission = self.engine.admit() if detection else None
            except asyncio.CancelledError:  # grpc ended the call while its message was awaited
                self._count(rpc, call, ended_before_read(context))
                raise
            except Exception as err:  # noqa: BLE001 - every failure gets a status
                await context.abort(*self._count(rpc, call, err))
            if admission is None:  # GetModelInfo: microseconds, on the loop
                response, code, message = self._serve(rpc, request_type, impl, raw, call)
            else:
                future = self._threads.submit(self._serve_admitted, admission, rpc, request_type, impl, raw,
                                              call)
                try:
                    response, code, message = await asyncio.wrap_future(future)
                except asyncio.CancelledError:  # the client left or its deadline passed
                    call.gone.set()  # the detection stops at its next stage and counts itself
                    raise
            # The abort's exception and this frame end up in a reference cycle that only the
            # cyclic GC frees, so the message must not stay in the frame (a fuzz's 12 MB
            # requests held ~1 GB until the GC ran; docs/RELIABILITY.md).
            del raw, requests
            if code is not grpc.StatusCode.OK:
                await context.abort(code, message)
            return response

        return behaviour

    def _refuse_unless_ready(self) -> None:
        if not self.ready.is_set():
            raise NotReadyError("the models are still warming up")
        if self.draining.is_set():
            raise NotReadyError("the server is shutting down")
        if not self.engine.has_room():  # before the message is read: a refusal costs no decoding
            raise OverloadedError("all detection slots and queue places are busy")

    def _serve_admitted(self, admission: Admission, *args) -> tuple[Message | None, grpc.StatusCode, str]:
        with admission:
            return self._serve(*args)

    def _serve(self, rpc: str, request_type: type[Message], impl: Callable[[Message, RequestCall], Message],
               raw: bytes, call: RequestCall) -> tuple[Message | None, grpc.StatusCode, str]:
        """Parse ``raw``, run ``impl``: (response or None, code, message), counted here, so a
        call whose client left mid-detection is counted too."""
        request_id = ""
        try:
            try:
                request = request_type.FromString(raw)
            except DecodeError as err:
                raise InvalidInputError(f"request: not a valid {request_type.DESCRIPTOR.full_name} "
                                        f"message ({err})") from None
            request_id = getattr(request, "request_id", "")
            response = impl(request, call)
        except Exception as err:  # noqa: BLE001 - every failure gets a status, bugs INTERNAL
            return None, *self._count(rpc, call, err, request_id)
        return response, *self._count(rpc, call, None)

    def _count(self, rpc: str, call: RequestCall, err: Exception | None,
               request_id: str = "") -> tuple[grpc.StatusCode, str]:
        """(code, message) of an outcome (``err`` None = OK), counted and timed."""
        code, message = (grpc.StatusCode.OK, "") if err is None else status_of(err, rpc, request_id)
        self.metrics.latency.labels(rpc).observe(time.perf_counter() - call.start)
        self.metrics.requests.labels(rpc, code.name).inc()
        return code, message


class RequestCall:
    """One RPC as a request thread sees it: when it started, the time left (None = no
    deadline) and whether the client is still waiting."""

    def __init__(self, context: grpc.aio.ServicerContext) -> None:
        self.start = time.perf_counter()
        self.gone = threading.Event()  # set on the loop when grpc cancels the call
        self._context = context

    def time_remaining(self) -> float | None:
        return self._context.time_remaining()

    def is_active(self) -> bool:
        remaining = self.time_remaining()
        return not self.gone.is_set() and (remaining is None or remaining > 0)


class _InFlight:
    def __init__(self, metrics: ServerMetrics) -> None:
        self.gauge = metrics.in_flight

    def __enter__(self) -> None:
        self.gauge.inc()

    def __exit__(self, *exc) -> None:
        self.gauge.dec()


class TokenAuthInterceptor(grpc.aio.ServerInterceptor):
    """Requires ``authorization: Bearer <token>`` on every RPC except the health service
    (Kubernetes' gRPC probes cannot send headers); a refusal reads nothing of the request."""

    def __init__(self, token: str, metrics: ServerMetrics) -> None:
        self._token = BearerToken(token)
        self.metrics = metrics

    async def intercept_service(self, continuation, handler_call_details):
        method = handler_call_details.method
        handler = await continuation(handler_call_details)
        if handler is None or method.startswith("/grpc.health.v1.Health/"):
            return handler
        sent = dict(handler_call_details.invocation_metadata or ()).get("authorization", "")
        if self._token.accepts(sent):
            return handler
        rpc, metrics = method.rsplit("/", 1)[-1], self.metrics

        async def deny(requests: AsyncIterator[bytes], context: grpc.aio.ServicerContext) -> None:
            metrics.requests.labels(rpc, grpc.StatusCode.UNAUTHENTICATED.name).inc()
            await context.abort(grpc.StatusCode.UNAUTHENTICATED, BearerToken.REFUSAL)

        # Whatever the method's kind, the refusal is a status alone, sent before any message.
        return grpc.stream_unary_rpc_method_handler(deny)
