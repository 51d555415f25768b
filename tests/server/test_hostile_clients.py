"""grasp-server against clients that hold calls or connections open, send what grpc refuses,
or abuse its logs: each over a real loopback socket, against a real server process."""

from __future__ import annotations

import contextlib
import logging
import socket
import struct
import subprocess
import threading
import time

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from graspd.client import wire
from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.core.camera import CameraIntrinsics
from graspd.server.config import HANDSHAKE_TIMEOUT_S, parse_config
from graspd.server.errors import LOGGED_ID_CHARS
from graspd.server.main import GraspServer

from ..live_server import free_port, server_command
from .test_server import cloud_request, metric, scrape, slow_request, stub, wait_until_in_flight

OWN_CONNECTION = [("grpc.use_local_subchannel_pool", 1)]  # a channel that shares no connection


def health_check(target: str, timeout: float = 5.0) -> int:
    channel = grpc.insecure_channel(target, options=OWN_CONNECTION)
    try:
        reply = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(), timeout=timeout)
        return reply.status
    finally:
        channel.close()


def idle_calls(target: str, method: str, count: int) -> tuple[grpc.Channel, threading.Event, list]:
    """``count`` calls on one connection that send headers and never a message, no deadline."""
    channel = grpc.insecure_channel(target, options=OWN_CONNECTION)
    never = threading.Event()

    def no_message():
        never.wait()
        yield from ()

    call = channel.stream_unary(method, lambda b: b, lambda b: b)
    return channel, never, [call.future(no_message()) for _ in range(count)]


def test_idle_calls_take_no_thread_health_and_detections_go_on(start_server) -> None:
    # Once 13 of these (the old pool's size) held every gRPC thread: health hung for minutes.
    server = start_server()
    held = [idle_calls(server.target, "/grpc.health.v1.Health/Check", 64),
            idle_calls(server.target, "/graspd.v1.GraspDetector/DetectGrasps", 16)]
    time.sleep(1.0)
    try:
        for _ in range(5):
            assert health_check(server.target) == health_pb2.HealthCheckResponse.SERVING
        channel = grpc.insecure_channel(server.target, options=OWN_CONNECTION)
        reply = stub_on(channel).DetectGrasps(cloud_request(disable_collision_detection=True), timeout=60)
        assert reply.frame_id == "camera"
        assert metric(scrape(server), "graspd_in_flight_requests") == 0  # idle calls hold no queue place
    finally:
        for channel, never, _ in held:
            never.set()
            channel.close()


def test_the_call_cap_refuses_and_idle_health_calls_end_at_the_read_limit(start_server) -> None:
    # grpc's own health service read its message unbounded: idle Check / Watch calls held
    # places under the call cap until their connection aged out (30 min).
    server = start_server("--max-calls", "8", "--request-read-timeout", "2")
    held = [idle_calls(server.target, "/grpc.health.v1.Health/Check", 6),
            idle_calls(server.target, "/grpc.health.v1.Health/Watch", 2)]
    try:
        time.sleep(0.5)
        with pytest.raises(grpc.RpcError) as refused:
            health_check(server.target)
        assert refused.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED  # the ninth call
        for _, _, calls in held:
            for call in calls:
                with pytest.raises(grpc.RpcError) as ended:
                    call.result(timeout=30)
                assert ended.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED, ended.value.details()
                assert "no message within 2 s" in ended.value.details()
        assert health_check(server.target) == health_pb2.HealthCheckResponse.SERVING  # places free again
    finally:
        for channel, never, _ in held:
            never.set()
            channel.close()


def test_health_watch_still_streams_its_status(grasp_server) -> None:
    # Watch is served as a request-streaming method now: a real Watch call must not notice.
    channel = grpc.insecure_channel(grasp_server.target, options=OWN_CONNECTION)
    try:
        replies = health_pb2_grpc.HealthStub(channel).Watch(health_pb2.HealthCheckRequest(), timeout=10)
        assert next(replies).status == health_pb2.HealthCheckResponse.SERVING
        replies.cancel()
    finally:
        channel.close()


def stub_on(channel: grpc.Channel):
    from graspd.client.proto.graspd.v1 import graspd_pb2_grpc as pb_grpc

    return pb_grpc.GraspDetectorStub(channel)


def test_a_call_without_a_deadline_waits_in_the_queue(start_server, slow_checkpoint) -> None:
    # No deadline used to read as centuries and overflow the queue's wait: INTERNAL.
    server = start_server("--max-concurrency", "1", "--checkpoint", str(slow_checkpoint))
    detector = stub(server.target)
    running = detector.DetectGrasps.future(slow_request(), timeout=120)
    wait_until_in_flight(server)
    time.sleep(0.3)  # its decoding, before it takes the slot
    queued = detector.DetectGrasps(cloud_request(request_id="no-deadline"))  # no timeout at all
    assert queued.request_id == "no-deadline" and queued.timings_ms["queue"] > 50
    running.result()


def test_a_full_server_refuses_before_reading_the_request(start_server, slow_checkpoint) -> None:
    # Bytes that do not parse are refused as busy, not as invalid: nothing was parsed.
    server = start_server("--max-concurrency", "1", "--max-queue", "0", "--checkpoint", str(slow_checkpoint))
    running = stub(server.target).DetectGrasps.future(slow_request(), timeout=120)
    wait_until_in_flight(server)
    raw = grpc.insecure_channel(server.target).unary_unary("/graspd.v1.GraspDetector/DetectGrasps")
    with pytest.raises(grpc.RpcError) as err:
        raw(b"\xff" * 64, timeout=30)
    assert err.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
    running.result()


def test_a_message_over_the_size_limit_is_counted(grasp_server) -> None:
    counted = {"rpc": "DetectGrasps", "code": "RESOURCE_EXHAUSTED"}
    before = metric(scrape(grasp_server), "graspd_requests_total", **counted)
    huge = pb.DetectGraspsRequest(point_cloud=pb.PointCloud(num_points=1_500_000, xyz=b"\0" * 18_000_000))
    with pytest.raises(grpc.RpcError) as err:
        stub(grasp_server.target).DetectGrasps(huge, timeout=30)
    assert err.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED  # grpc's answer, before any handler
    give_up = time.monotonic() + 10
    while metric(scrape(grasp_server), "graspd_requests_total", **counted) < before + 1:
        assert time.monotonic() < give_up, "the refusal was never counted"
        time.sleep(0.1)


def test_silent_tcp_connections_are_closed(grasp_server) -> None:
    # They were held for minutes: 54 of them exhausted `ulimit -n 64`.
    port = int(grasp_server.target.rsplit(":", 1)[1])
    sockets = [socket.create_connection(("127.0.0.1", port), timeout=5) for _ in range(10)]
    give_up = time.monotonic() + HANDSHAKE_TIMEOUT_S + 10
    try:
        for s in sockets:
            s.settimeout(max(give_up - time.monotonic(), 0.1))
            try:
                while s.recv(4096):  # the server's SETTINGS, then the close
                    pass
            except ConnectionResetError:
                pass
            except TimeoutError:
                pytest.fail(f"a silent connection was still open after {HANDSHAKE_TIMEOUT_S + 10:g} s")
    finally:
        for s in sockets:
            s.close()
    assert health_check(grasp_server.target) == health_pb2.HealthCheckResponse.SERVING


def test_keep_instance_ids_are_kept_before_the_top_k_cut(grasp_server) -> None:
    # A big box (id 1) and a smaller one (id 2): the top 5 on id 2 once came back empty, the
    # filter having been applied to the overall top 5.
    intrinsics = CameraIntrinsics(160, 120, 154.0, 154.0, 80.0, 60.0)
    depth = np.full(intrinsics.shape, 600, dtype=np.uint16)
    mask = np.zeros(intrinsics.shape, dtype=np.uint8)
    depth[20:100, 20:110], mask[20:100, 20:110] = 520, 1
    depth[50:80, 120:150], mask[50:80, 120:150] = 570, 2
    image, packed = wire.depth_to_proto(depth, intrinsics), wire.mask_to_proto(mask)

    def grasps(keep: list[int], top: int):
        request = pb.DetectGraspsRequest(depth_image=image, instance_mask=packed, keep_instance_ids=keep,
                                         max_grasps=top, disable_collision_detection=True)
        return wire.grasps_from_proto(stub(grasp_server.target).DetectGrasps(request, timeout=60).grasps)

    everything = grasps([], 1000)
    assert (everything.object_ids[:5] == 2).sum() < 5  # the overall top 5 is not all on id 2
    on_the_small_box = grasps([2], 1000)
    assert len(on_the_small_box) >= 1 and set(on_the_small_box.object_ids) == {2}
    top = grasps([2], 5)
    assert len(top) == min(5, len(on_the_small_box))
    np.testing.assert_array_equal(top.array, on_the_small_box[:5].array)


def test_metrics_connection_errors_are_one_line_each(start_server, self_signed) -> None:
    key, cert = self_signed
    server = start_server("--tls-cert", str(cert), "--tls-key", str(key), wait=False)
    server.wait_serving(tls=cert)
    for _ in range(20):  # plaintext to the TLS endpoint: each once logged a 20-line traceback
        with socket.create_connection(("127.0.0.1", server.metrics_port), timeout=5) as s:
            s.sendall(b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n")
            with contextlib.suppress(OSError):
                s.recv(1024)
    for _ in range(5):  # a reset midway through the request line
        s = socket.create_connection(("127.0.0.1", server.metrics_port), timeout=5)
        s.sendall(b"\x16\x03\x01\x00\xa5\x01\x00\x00")  # the first bytes of a TLS ClientHello
        s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        s.close()
    time.sleep(1.0)
    log = server.output()
    lines = [line for line in log.splitlines() if "/metrics" in line]
    assert "Traceback" not in log, log[-3000:]
    assert 10 <= len(lines) <= 11, lines  # 10 a minute, the rest counted in the next line
    assert all(line.count("/metrics: connection from 127.0.0.1 failed") == 1 for line in lines)


def in_process_server(server_checkpoint, *flags: str) -> GraspServer:
    config = parse_config(["--port", str(free_port()), "--metrics-port", "0", "--checkpoint",
                           str(server_checkpoint), "--segmentation", "plane-dbscan", "--no-warmup",
                           "--shutdown-delay", "0", *flags])
    server = GraspServer(config)
    server.start()
    return server


def test_a_request_id_reaches_the_log_as_one_bounded_token(server_checkpoint, monkeypatch, caplog) -> None:
    server = in_process_server(server_checkpoint, "--host", "127.0.0.1")
    try:
        monkeypatch.setattr(server.engine.detector, "detect", lambda *a, **k: 1 / 0)
        forged = "robot-1\n2026-12-25 grasp-server INFO SERVING a forged line" + "x" * 4_000_000
        with caplog.at_level(logging.ERROR, logger="graspd.server"), pytest.raises(grpc.RpcError) as err:
            stub(f"127.0.0.1:{server.port}").DetectGrasps(cloud_request(request_id=forged), timeout=60)
        assert err.value.code() == grpc.StatusCode.INTERNAL
        logged = [r.getMessage() for r in caplog.records if "request_id=" in r.getMessage()]
        assert len(logged) == 1 and "\n" not in logged[0] and len(logged[0]) < 2 * LOGGED_ID_CHARS + 100
        assert "request_id=robot-1?2026-12-25?grasp-server" in logged[0] and "chars)" in logged[0]
        assert err.value.details().startswith("internal error, request_id=robot-1?2026")
    finally:
        server.stop()


def test_an_ipv6_host_needs_no_brackets(server_checkpoint) -> None:
    try:
        socket.create_server(("::1", 0), family=socket.AF_INET6).close()
    except OSError:
        pytest.skip("no IPv6 loopback here")
    server = in_process_server(server_checkpoint, "--host", "::1")
    try:
        assert health_check(f"[::1]:{server.port}") == health_pb2.HealthCheckResponse.SERVING
    finally:
        server.stop()


@pytest.mark.parametrize(("flags", "message"), [
    (["--port", "70000"], "grasp-server: --port: must be <= 65535, got 70000"),
    (["--metrics-port", "65536"], "grasp-server: --metrics-port: must be <= 65535, got 65536"),
    (["--port", "many"], "grasp-server: error: argument --port: invalid int value: 'many'"),
    (["--no-such-flag"], "grasp-server: error: unrecognized arguments: --no-such-flag"),
    (["--max-calls", "0"], "grasp-server: --max-calls: must be >= 1, got 0"),
    (["--request-read-timeout", "inf"],
     "grasp-server: --request-read-timeout: must be > 0 and finite, got inf"),
])
def test_every_flag_error_is_one_line_and_exit_2(flags, message) -> None:
    result = subprocess.run(server_command(*flags), capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stderr.splitlines() == [message], result.stderr

