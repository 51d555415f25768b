"""grasp-server over a real loopback socket: every RPC, health, reflection, metrics, bad input,
deadlines, overload, SIGTERM drain, a token + TLS protected server and start-up failures."""

from __future__ import annotations

import re
import signal
import subprocess
import time
import urllib.request
from concurrent.futures import ThreadPoolExecutor

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha.proto_reflection_descriptor_database import ProtoReflectionDescriptorDatabase

from graspd.client import wire
from graspd.client.local_server import LocalServer
from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.client.proto.graspd.v1 import graspd_pb2_grpc as pb_grpc
from graspd.client.sdk import GraspClient, GraspdError
from graspd.core.camera import CameraIntrinsics
from graspd.models import native_conv
from graspd.models.sampling import NUM_SEEDS
from graspd.models.shipped import SHIPPED_GRASP_CHECKPOINT

from ..live_server import free_port, server_command, table_scene

INTRINSICS = CameraIntrinsics(160, 120, 154.0, 154.0, 80.0, 60.0)


def stub(target: str) -> pb_grpc.GraspDetectorStub:
    return pb_grpc.GraspDetectorStub(grpc.insecure_channel(target))


def cloud_request(points: np.ndarray | None = None, **fields) -> pb.DetectGraspsRequest:
    cloud = wire.points_to_proto(table_scene() if points is None else points)
    return pb.DetectGraspsRequest(point_cloud=cloud, **fields)


def box_depth() -> tuple[np.ndarray, np.ndarray]:
    """uint16 millimetre depth of a table at 0.6 m with a 4 cm box, and its instance mask (box = 1)."""
    depth = np.full(INTRINSICS.shape, 600, dtype=np.uint16)
    mask = np.zeros(INTRINSICS.shape, dtype=np.uint8)
    depth[45:75, 65:95] = 560
    mask[45:75, 65:95] = 1
    return depth, mask


def scrape(server, token: str | None = None, ca=None) -> str:
    """/metrics of server; over https trusting ``ca`` when given, with the bearer token if any."""
    import ssl

    url, context = server.metrics_url, None
    if ca is not None:
        url, context = url.replace("http://", "https://"), ssl.create_default_context(cafile=str(ca))
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    return urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=5,
                                  context=context).read().decode()


def metric(text: str, name: str, /, **labels: str) -> float:
    """The value of one sample in Prometheus text (0 when absent)."""
    for line in text.splitlines():
        if line.startswith(name + "{") or line.startswith(name + " "):
            found = dict(re.findall(r'(\w+)="([^"]*)"', line.split(" ")[0]))
            if all(found.get(k) == v for k, v in labels.items()):
                return float(line.rsplit(" ", 1)[1])
    return 0.0


# -- the shared server ------------------------------------------------------------------------
def test_detect_points_ranked_with_timings_and_world_frame(grasp_server) -> None:
    detector = stub(grasp_server.target)
    reply = detector.DetectGrasps(cloud_request(request_id="req-1", disable_collision_detection=True,
                                                max_grasps=20))
    assert reply.request_id == "req-1" and reply.frame_id == "camera"
    assert reply.model_name == "tiny-server" and len(reply.model_version) == 12
    assert 0 < len(reply.grasps) <= 20
    scores = [g.score for g in reply.grasps]
    assert scores == sorted(scores, reverse=True)
    stages = {"preprocess", "backbone", "seeding", "grouping", "collision", "nms", "total"}
    assert stages <= set(reply.timings_ms)
    assert reply.timings_ms["total"] >= reply.timings_ms["backbone"] > 0

    T = np.eye(4)
    T[:3, 3] = (1.0, 2.0, 3.0)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    world = detector.DetectGrasps(cloud_request(disable_collision_detection=True, max_grasps=20,
                                                camera_to_world=wire.pose_to_proto(T)))
    assert world.frame_id == "world"
    camera_set, world_set = wire.grasps_from_proto(reply.grasps), wire.grasps_from_proto(world.grasps)
    np.testing.assert_allclose(world_set.translations, camera_set.transformed(T).translations, atol=1e-5)


def test_options_filter_grasps(grasp_server) -> None:
    detector = stub(grasp_server.target)
    everything = wire.grasps_from_proto(detector.DetectGrasps(
        cloud_request(disable_collision_detection=True, max_grasps=1000)).grasps)
    assert len(everything) > 3
    cut = float(np.median(everything.scores))
    strong = wire.grasps_from_proto(detector.DetectGrasps(
        cloud_request(disable_collision_detection=True, max_grasps=1000, min_score=cut)).grasps)
    assert len(strong) < len(everything) and (strong.scores > cut).all()
    narrow = wire.grasps_from_proto(detector.DetectGrasps(
        cloud_request(disable_collision_detection=True, max_grasps=1000, max_gripper_width=0.03)).grasps)
    assert (narrow.widths <= 0.03 + 1e-6).all()
    checked = detector.DetectGrasps(cloud_request(max_grasps=1000))
    assert len(checked.grasps) <= len(everything)
    one_seed = detector.DetectGrasps(cloud_request(disable_collision_detection=True, max_grasps=1000,
                                                   num_seeds=1, grasps_per_seed=1))
    assert len(one_seed.grasps) == 1  # one grasp per seed (its best view, angle and depth)
    angles = wire.grasps_from_proto(detector.DetectGrasps(cloud_request(
        disable_collision_detection=True, max_grasps=1000, num_seeds=1, grasps_per_seed=3)).grasps)
    # The seed's best grasp, then up to two more angles 45 degrees apart, ranked after it.
    assert 2 <= len(angles) <= 3 and np.allclose(angles.translations, angles.translations[0])
    assert angles.scores[0] == pytest.approx(one_seed.grasps[0].score)
    limits = detector.GetModelInfo(pb.GetModelInfoRequest()).limits
    assert limits.max_grasps_per_seed == 4 and 1 <= limits.default_grasps_per_seed <= 4
    # num_seeds 0 is the limits' default (not the model's own 64): the same grasps as asking for it.
    assert limits.default_num_seeds == NUM_SEEDS <= limits.max_seeds
    explicit = wire.grasps_from_proto(detector.DetectGrasps(cloud_request(
        disable_collision_detection=True, max_grasps=1000, num_seeds=NUM_SEEDS)).grasps)
    assert np.array_equal(explicit.array, everything.array)


def test_detect_depth_with_instance_mask_keeps_requested_ids(grasp_server) -> None:
    depth, mask = box_depth()
    request = pb.DetectGraspsRequest(depth_image=wire.depth_to_proto(depth, INTRINSICS),
                                     instance_mask=wire.mask_to_proto(mask), keep_instance_ids=[1],
                                     balanced_sampling=True, disable_collision_detection=True)
    reply = stub(grasp_server.target).DetectGrasps(request)
    assert len(reply.grasps) > 0
    assert {g.object_id for g in reply.grasps} == {1}


def test_balanced_sampling_segments_a_cloud_on_its_own(grasp_server) -> None:
    reply = stub(grasp_server.target).DetectGrasps(cloud_request(balanced_sampling=True,
                                                                 disable_collision_detection=True))
    assert "segmentation" in reply.timings_ms
    assert {g.object_id for g in reply.grasps} - {0}  # grasps carry the segmenter's object ids


def test_model_info(grasp_server) -> None:
    info = stub(grasp_server.target).GetModelInfo(pb.GetModelInfoRequest())
    kinds = {m.kind: m for m in info.models}
    assert kinds["grasp"].name == "tiny-server" and '"num_seeds": 64' in kinds["grasp"].config_json
    assert kinds["segmentation"].name == "plane-dbscan"
    assert info.gripper.max_width == pytest.approx(0.1) and info.gripper.name == "graspnet"
    assert info.limits.max_points == 1_000_000 and info.limits.max_depth_pixels == 1280 * 720
    assert info.server_version


def test_health_and_reflection(grasp_server) -> None:
    channel = grpc.insecure_channel(grasp_server.target)
    health = health_pb2_grpc.HealthStub(channel)
    for service in ("", "graspd.v1.GraspDetector"):
        assert health.Check(health_pb2.HealthCheckRequest(service=service)).status == \
            health_pb2.HealthCheckResponse.SERVING
    database = ProtoReflectionDescriptorDatabase(channel)
    assert {"graspd.v1.GraspDetector", "grpc.health.v1.Health"} <= set(database.get_services())
    method = database.FindFileContainingSymbol("graspd.v1.GraspDetector")
    assert "DetectGrasps" in str(method)


def _bad_requests() -> dict[str, tuple[pb.DetectGraspsRequest, str]]:
    nan = table_scene()
    nan[5] = np.nan
    inf_cloud = pb.PointCloud(num_points=len(nan), xyz=nan.astype("<f4").tobytes())
    depth, mask = box_depth()
    good_depth = wire.depth_to_proto(depth, INTRINSICS)
    bad_fx = pb.DepthImage()
    bad_fx.CopyFrom(good_depth)
    bad_fx.intrinsics.fx = 0.0
    tiny_fx = pb.DepthImage()
    tiny_fx.CopyFrom(good_depth)
    tiny_fx.intrinsics.fx = 1e-308  # once answered "points must be finite"
    far = table_scene()
    far[17] = (0.0, 0.0, 82.0)  # beyond the sparse grid; once refused only if sampled
    far_depth = depth.astype(np.float32) / 1000
    far_depth[:5] = 100.0  # no-return pixels sent as 100 m
    tiny_scale = wire.depth_to_proto(depth, INTRINSICS)
    tiny_scale.depth_scale = 1e-40  # every raw value / 1e-40 overflows float32: once "no valid pixel"
    huge_pose = pb.Pose(position=pb.Vec3(x=1e308, y=1e308, z=1e308), orientation=pb.Quaternion(w=1))
    return {
        "no input": (pb.DetectGraspsRequest(), "input"),
        "NaN point": (pb.DetectGraspsRequest(point_cloud=inf_cloud), "point_cloud.xyz"),
        "zero points": (pb.DetectGraspsRequest(point_cloud=pb.PointCloud(num_points=0)),
                        "point_cloud.num_points"),
        "too many points": (pb.DetectGraspsRequest(point_cloud=pb.PointCloud(num_points=1_000_001)),
                            "point_cloud.num_points"),
        "byte length": (pb.DetectGraspsRequest(point_cloud=pb.PointCloud(num_points=10, xyz=b"\0" * 119)),
                        "point_cloud.xyz"),
        "bad intrinsics": (pb.DetectGraspsRequest(depth_image=bad_fx), "depth_image.intrinsics.fx"),
        "depth bytes": (pb.DetectGraspsRequest(depth_image=pb.DepthImage(
            width=4, height=4, data=b"\0" * 31, depth_scale=1000, intrinsics=pb.Intrinsics(fx=1, fy=1))),
            "depth_image.data"),
        "empty depth": (pb.DetectGraspsRequest(depth_image=wire.depth_to_proto(0 * depth, INTRINSICS)),
                        "depth_image.data"),
        "empty workspace": (cloud_request(workspace=pb.Box(min=pb.Vec3(x=5, y=5, z=5),
                                                           max=pb.Vec3(x=6, y=6, z=6))),
                            "workspace"),
        "inverted workspace": (cloud_request(workspace=pb.Box(min=pb.Vec3(z=1.0), max=pb.Vec3(z=0.5))),
                               "workspace"),
        "mask size": (pb.DetectGraspsRequest(depth_image=good_depth, instance_mask=b"\1" * 7),
                      "instance_mask"),
        "mask on a cloud": (cloud_request(instance_mask=b"\1"), "instance_mask"),
        "max grasps": (cloud_request(max_grasps=100_000), "max_grasps"),
        "num seeds": (cloud_request(num_seeds=100_000), "num_seeds"),
        "grasps per seed": (cloud_request(grasps_per_seed=5), "grasps_per_seed: 5 exceeds the limit of 4"),
        "gripper width": (cloud_request(max_gripper_width=0.5), "max_gripper_width"),
        "min score": (cloud_request(min_score=float("nan")), "min_score"),
        "pose": (cloud_request(camera_to_world=pb.Pose()), "camera_to_world.orientation"),
        "tiny focal length": (pb.DetectGraspsRequest(depth_image=tiny_fx), "depth_image.intrinsics.fx"),
        "point beyond the grid": (cloud_request(far), "point_cloud.points: 1 points lie beyond 80 m"),
        "depth beyond the grid": (pb.DetectGraspsRequest(depth_image=wire.depth_to_proto(far_depth,
                                                                                          INTRINSICS)),
                                  "depth_image.data: 800 points lie beyond 80 m"),
        "pose far away": (cloud_request(camera_to_world=huge_pose), "camera_to_world.position"),
        "tiny depth scale": (pb.DetectGraspsRequest(depth_image=tiny_scale), "depth_image.depth_scale"),
    }


@pytest.mark.parametrize("case", sorted(_bad_requests()))
def test_bad_input_is_invalid_argument_naming_the_field(grasp_server, case) -> None:
    request, field = _bad_requests()[case]
    with pytest.raises(grpc.RpcError) as err:
        stub(grasp_server.target).DetectGrasps(request, timeout=30)
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert err.value.details().startswith(field), err.value.details()


@pytest.mark.parametrize("payload", [b"\xff" * 64, b"\x0a\xff\xff\xff\x7f" + b"\0" * 8,
                                     cloud_request().SerializeToString()[:-7]],
                         ids=["random", "bad length", "truncated"])
def test_malformed_bytes_are_invalid_argument_and_counted(grasp_server, payload) -> None:
    channel = grpc.insecure_channel(grasp_server.target)
    raw = channel.unary_unary("/graspd.v1.GraspDetector/DetectGrasps")  # bytes in, bytes out
    counted = {"rpc": "DetectGrasps", "code": "INVALID_ARGUMENT"}
    before = metric(scrape(grasp_server), "graspd_requests_total", **counted)
    with pytest.raises(grpc.RpcError) as err:
        raw(payload, timeout=30)
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert err.value.details().startswith("request: not a valid graspd.v1.DetectGraspsRequest")
    assert metric(scrape(grasp_server), "graspd_requests_total", **counted) == before + 1
    assert stub(grasp_server.target).GetModelInfo(pb.GetModelInfoRequest(), timeout=30).models


def test_oversized_message_is_refused_and_the_server_keeps_serving(grasp_server) -> None:
    huge = pb.DetectGraspsRequest(point_cloud=pb.PointCloud(num_points=1_500_000, xyz=b"\0" * 18_000_000))
    detector = stub(grasp_server.target)
    with pytest.raises(grpc.RpcError) as err:
        detector.DetectGrasps(huge, timeout=30)
    assert err.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert len(detector.DetectGrasps(cloud_request(disable_collision_detection=True)).grasps) > 0


def test_metrics_scrape(grasp_server) -> None:
    detector = stub(grasp_server.target)
    before = scrape(grasp_server)
    detector.DetectGrasps(cloud_request())
    with pytest.raises(grpc.RpcError):
        detector.DetectGrasps(pb.DetectGraspsRequest())
    detector.GetModelInfo(pb.GetModelInfoRequest())
    after = scrape(grasp_server)
    for rpc, code in (("DetectGrasps", "OK"), ("DetectGrasps", "INVALID_ARGUMENT"), ("GetModelInfo", "OK")):
        assert metric(after, "graspd_requests_total", rpc=rpc, code=code) == \
            metric(before, "graspd_requests_total", rpc=rpc, code=code) + 1
    assert metric(after, "graspd_request_latency_seconds_count", rpc="DetectGrasps") >= 2
    assert metric(after, "graspd_stage_latency_seconds_count", stage="backbone") >= 1
    assert metric(after, "graspd_input_points_sum") >= len(table_scene())
    assert metric(after, "graspd_grasps_returned_count") >= 1
    assert metric(after, "graspd_in_flight_requests") == 0
    assert metric(after, "graspd_model_info", kind="grasp", name="tiny-server") == 1
    assert metric(after, "graspd_sparse_conv_native") == int(native_conv.available())  # a CPU server


# -- servers of their own ---------------------------------------------------------------------
def slow_request(**fields) -> pb.DetectGraspsRequest:
    """300 k points with balanced sampling: with ``slow_checkpoint``, about half a second."""
    rng = np.random.default_rng(1)
    table = np.c_[rng.uniform(-0.4, 0.4, (300_000, 2)), rng.normal(0.6, 0.001, 300_000)]
    return cloud_request(np.concatenate([table, table_scene()]).astype(np.float32), balanced_sampling=True,
                         **fields)


def wait_until_in_flight(server: LocalServer) -> None:
    """Until the server holds a request: a fixed sleep would race the 3.6 MB upload."""
    give_up = time.monotonic() + 30
    while metric(scrape(server), "graspd_in_flight_requests") < 1:
        assert time.monotonic() < give_up, "the request never reached the server"
        time.sleep(0.02)


def test_deadline_stops_queued_work_and_overload_is_resource_exhausted(start_server, slow_checkpoint) -> None:
    server = start_server("--max-concurrency", "1", "--max-queue", "1", "--checkpoint", str(slow_checkpoint))
    detector = stub(server.target)

    def server_saw_deadlines(count: int) -> None:
        deadline = time.monotonic() + 10
        while metric(scrape(server), "graspd_requests_total", rpc="DetectGrasps",
                     code="DEADLINE_EXCEEDED") < count:
            assert time.monotonic() < deadline, "the server never noticed the expired deadline"
            time.sleep(0.2)

    # Running: the deadline passes during the detection; it stops at the next stage
    # (a server that finished it would count the request as OK).
    with pytest.raises(grpc.RpcError) as err:
        detector.DetectGrasps(slow_request(), timeout=0.3)
    assert err.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
    server_saw_deadlines(1)
    # Queued behind a running request: it leaves the queue when its deadline passes.
    running = detector.DetectGrasps.future(slow_request(), timeout=60)
    wait_until_in_flight(server)
    time.sleep(0.05)  # its decoding, before it takes the slot
    with pytest.raises(grpc.RpcError) as err:
        detector.DetectGrasps(cloud_request(), timeout=0.2)
    assert err.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
    running.result()
    server_saw_deadlines(2)
    assert metric(scrape(server), "graspd_requests_total", rpc="DetectGrasps", code="OK") == 1

    # One slot and one queue place: of four simultaneous slow requests at least one is refused.
    with ThreadPoolExecutor(4) as pool:
        requests = [slow_request() for _ in range(4)]
        calls = [pool.submit(detector.DetectGrasps.future, r, timeout=60) for r in requests]
        outcomes = []
        for call in calls:
            try:
                call.result().result()
                outcomes.append(grpc.StatusCode.OK)
            except grpc.RpcError as rpc_error:
                outcomes.append(rpc_error.code())
    assert grpc.StatusCode.RESOURCE_EXHAUSTED in outcomes and grpc.StatusCode.OK in outcomes
    assert set(outcomes) <= {grpc.StatusCode.OK, grpc.StatusCode.RESOURCE_EXHAUSTED}
    assert len(detector.DetectGrasps(cloud_request()).grasps) >= 0  # still serving


def test_sigterm_drains_in_flight_requests(start_server, slow_checkpoint) -> None:
    server = start_server("--grace-seconds", "30", "--shutdown-delay", "3",
                          "--checkpoint", str(slow_checkpoint))
    detector = stub(server.target)
    in_flight = detector.DetectGrasps.future(slow_request(request_id="drained"), timeout=60)
    wait_until_in_flight(server)
    server.process.send_signal(signal.SIGTERM)
    # The port stays open for the shutdown delay: a probe sees NOT_SERVING, a new detection
    # gets a retryable UNAVAILABLE (the SDK's retries then go to another server).
    with GraspClient(server.target, timeout=5.0, retries=0) as client:
        give_up = time.monotonic() + 3
        while client.health() != "NOT_SERVING":
            assert time.monotonic() < give_up, "health never said NOT_SERVING"
            time.sleep(0.05)
        with pytest.raises(GraspdError) as refused:
            client.detect_points(table_scene())
        assert refused.value.code is grpc.StatusCode.UNAVAILABLE
        assert "shutting down" in refused.value.details
    assert in_flight.result().request_id == "drained"
    assert server.process.wait(60) == 0
    assert "draining" in server.output() and "stopped" in server.output()
    with pytest.raises(grpc.RpcError) as err:
        detector.DetectGrasps(cloud_request(), timeout=5)
    assert err.value.code() == grpc.StatusCode.UNAVAILABLE


def test_wait_for_server_rides_out_a_kill_and_restart(start_server) -> None:
    first = start_server()
    waiting = GraspClient(first.target, timeout=120.0, wait_for_server=True)
    failing = GraspClient(first.target, timeout=120.0)
    assert waiting.detect_points(table_scene(), collision=False).model_name == "tiny-server"
    first.stop(signal.SIGKILL)
    start = time.monotonic()
    with pytest.raises(GraspdError) as err:  # without waiting: UNAVAILABLE once the retries are spent
        failing.detect_points(table_scene(), collision=False)
    assert err.value.code is grpc.StatusCode.UNAVAILABLE and time.monotonic() - start < 10
    with ThreadPoolExecutor(1) as pool:
        call = pool.submit(waiting.detect_points, table_scene(), collision=False, request_id="rode-out")
        time.sleep(1.0)
        assert not call.done()  # waiting for a server, not failed
        start_server(port=first.port, wait=False)  # the restart, on the same port
        assert call.result(timeout=180).request_id == "rode-out"
    waiting.close()
    failing.close()


def test_token_and_tls(start_server, self_signed, tmp_path) -> None:
    key, cert = self_signed
    token_file = tmp_path / "token"
    token_file.write_text("s3cret\n")
    server = start_server("--token-file", str(token_file), "--tls-cert", str(cert), "--tls-key", str(key),
                          wait=False)
    server.wait_serving(tls=cert)  # health needs no token: probes cannot send one
    credentials = grpc.ssl_channel_credentials(cert.read_bytes())
    channel = grpc.secure_channel(server.target, credentials)
    detector = pb_grpc.GraspDetectorStub(channel)
    for metadata in ((), (("authorization", "Bearer wrong"),)):
        with pytest.raises(grpc.RpcError) as err:
            detector.GetModelInfo(pb.GetModelInfoRequest(), metadata=metadata)
        assert err.value.code() == grpc.StatusCode.UNAUTHENTICATED
    good = (("authorization", "Bearer s3cret"),)
    assert detector.GetModelInfo(pb.GetModelInfoRequest(), metadata=good).models
    assert len(detector.DetectGrasps(cloud_request(disable_collision_detection=True), metadata=good).grasps)
    assert metric(scrape(server, "s3cret", cert), "graspd_requests_total", rpc="GetModelInfo",
                  code="UNAUTHENTICATED") == 2
    with pytest.raises(grpc.RpcError):  # plaintext against a TLS port
        stub(server.target).GetModelInfo(pb.GetModelInfoRequest(), metadata=good, timeout=3)


def test_mutual_tls_and_a_guarded_metrics_endpoint(start_server, mtls_certs, tmp_path) -> None:
    import ssl
    import urllib.error

    c = mtls_certs
    token_file = tmp_path / "token"
    token_file.write_text("s3cret\n")
    server = start_server("--tls-cert", str(c["server_cert"]), "--tls-key", str(c["server_key"]),
                          "--tls-client-ca", str(c["ca"]), "--token-file", str(token_file), wait=False)

    def client(cert: str | None) -> GraspClient:
        files = {} if cert is None else {"client_cert": c[f"{cert}_cert"], "client_key": c[f"{cert}_key"]}
        return GraspClient(server.target, timeout=5.0, tls=c["ca"], token="s3cret", retries=0, **files)

    give_up = time.monotonic() + 180
    with client("client") as robot:
        while True:  # health needs no token, but a certificate: the TLS handshake comes first
            try:
                if robot.health() == "SERVING":
                    break
            except GraspdError:
                pass
            assert server.process.poll() is None and time.monotonic() < give_up, server.output()
            time.sleep(0.3)
        assert robot.model_info().models
        assert len(robot.detect_points(table_scene(), collision=False).grasps)
    for cert in (None, "stranger"):  # no certificate, or one from a CA the server does not trust
        with client(cert) as intruder, pytest.raises(GraspdError) as err:
            intruder.health()
        assert err.value.code is grpc.StatusCode.UNAVAILABLE

    url = f"https://127.0.0.1:{server.metrics_port}/metrics"

    def scrape_as(cert: str | None, token: str | None) -> int:
        context = ssl.create_default_context(cafile=str(c["ca"]))
        if cert is not None:
            context.load_cert_chain(str(c[f"{cert}_cert"]), str(c[f"{cert}_key"]))
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        try:
            with urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=5,
                                        context=context) as reply:
                assert b"graspd_requests_total" in reply.read()
                return reply.status
        except urllib.error.HTTPError as refused:
            return refused.code

    assert scrape_as("client", "s3cret") == 200
    assert scrape_as("client", None) == 401 and scrape_as("client", "wrong") == 401
    for cert in (None, "stranger"):
        with pytest.raises((ssl.SSLError, urllib.error.URLError, ConnectionError)):
            scrape_as(cert, "s3cret")
    with pytest.raises((urllib.error.URLError, ConnectionError)):  # plaintext against the TLS endpoint
        urllib.request.urlopen(f"http://127.0.0.1:{server.metrics_port}/metrics", timeout=5).read()
    assert scrape_as("client", "s3cret") == 200  # the refused attempts left the endpoint serving


def test_metrics_need_the_token_when_one_is_set(start_server, tmp_path) -> None:
    import urllib.error

    token_file = tmp_path / "token"
    token_file.write_text("s3cret\n")
    server = start_server("--token-file", str(token_file))
    with pytest.raises(urllib.error.HTTPError) as refused:
        scrape(server)
    assert refused.value.code == 401
    assert "graspd_requests_total" in scrape(server, "s3cret")


BAD_STARTS = {"missing": "nowhere.pt", "corrupt": "not a readable checkpoint",
              "empty": "not a readable checkpoint", "config {}": "do not make a grasp model",
              "config []": "a config that is not a JSON object", "NaN weights": "hold NaN or inf values",
              "port in use": "--port", "negative threshold": "--collision-thresh: must be >= 0",
              "pickle payload": "not a readable checkpoint: UnpicklingError",
              "client CA without TLS": "--tls-client-ca: needs --tls-cert",
              "negative shutdown delay": "--shutdown-delay: must be >= 0",
              "not the card's file": "does not match its model card"}
EXTRA_FLAGS = {"negative threshold": ("--collision-thresh", "-0.5"),
               "client CA without TLS": ("--tls-client-ca", "ca.pem"),
               "negative shutdown delay": ("--shutdown-delay", "-1")}


class _Payload:
    """Unpickling this runs code: it writes the file named in ``marker``."""

    def __init__(self, marker) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.mark.parametrize("problem", sorted(BAD_STARTS))
def test_bad_start_fails_with_one_line(problem, server_checkpoint, tmp_path) -> None:
    import torch

    checkpoint, port = server_checkpoint, free_port()
    if problem == "missing":
        checkpoint = tmp_path / "nowhere.pt"
    elif problem in ("corrupt", "empty"):
        checkpoint = tmp_path / f"{problem}.pt"
        checkpoint.write_bytes(server_checkpoint.read_bytes()[:5000] if problem == "corrupt" else b"")
    elif problem.startswith("config"):
        payload = torch.load(server_checkpoint, weights_only=True)
        payload["config"] = problem.split()[1]
        checkpoint = tmp_path / "config.pt"
        torch.save(payload, checkpoint)
    elif problem == "pickle payload":  # a checkpoint that would run code if unpickled
        marker = tmp_path / "code-ran"
        payload = torch.load(server_checkpoint, weights_only=True)
        payload["metadata"] = _Payload(marker)
        checkpoint = tmp_path / "malicious.pt"
        torch.save(payload, checkpoint)
    elif problem == "NaN weights":  # once: loaded, warmed up, SERVING, 0 grasps for every request
        payload = torch.load(server_checkpoint, weights_only=True)
        name = next(k for k, v in payload["state_dict"].items() if v.is_floating_point())
        payload["state_dict"][name] = torch.full_like(payload["state_dict"][name], float("nan"))
        checkpoint = tmp_path / "nan.pt"
        torch.save(payload, checkpoint)
    elif problem == "not the card's file":  # a card beside it quotes another file's hash
        checkpoint = tmp_path / "swapped.pt"
        checkpoint.write_bytes(server_checkpoint.read_bytes())
        card = SHIPPED_GRASP_CHECKPOINT.with_suffix(".md").read_text()
        checkpoint.with_suffix(".md").write_text(card)
    extra = EXTRA_FLAGS.get(problem, ())
    command = server_command("--host", "127.0.0.1", "--port", str(port), "--metrics-port", "0",
                             "--checkpoint", str(checkpoint), "--segmentation", "plane-dbscan", *extra)
    if problem == "port in use":
        import socket

        with socket.socket() as taken:
            taken.bind(("127.0.0.1", port))
            taken.listen()
            result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    else:
        result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    message = result.stderr.strip().splitlines()
    assert len(message) == 1 and message[0].startswith("grasp-server: "), result.stderr
    assert BAD_STARTS[problem] in message[0]
    if problem == "pickle payload":
        assert not (tmp_path / "code-ran").exists()  # refused without running it
        torch.load(checkpoint, weights_only=False)  # the payload is live: plain unpickling runs it
        assert (tmp_path / "code-ran").exists()


def test_collision_threshold_flag_and_variable_reach_the_detector(server_checkpoint) -> None:
    from graspd.models.collision_detector import COLLISION_THRESH
    from graspd.server.config import parse_config
    from graspd.server.main import GraspServer

    base = ["--host", "127.0.0.1", "--metrics-port", "0", "--checkpoint", str(server_checkpoint),
            "--segmentation", "plane-dbscan", "--no-warmup", "--shutdown-delay", "0"]
    for flags, environ, expected in ((["--collision-thresh", "0.01"], {}, 0.01),
                                     ([], {"GRASPD_COLLISION_THRESH": "0.02"}, 0.02),
                                     ([], {}, COLLISION_THRESH)):
        server = GraspServer(parse_config([*base, "--port", str(free_port()), *flags], environ))
        try:
            assert server.engine.detector.collision.collision_thresh == expected
        finally:
            server.stop()
