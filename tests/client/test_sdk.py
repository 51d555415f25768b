"""graspd.client.sdk against real grasp-server processes over loopback: no mocks."""

from __future__ import annotations

import json
import subprocess
import sys
import time
import urllib.request

import grpc
import numpy as np
import pytest

from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.client.sdk import Detection, GraspClient, GraspdError, service_config
from graspd.core.camera import CameraIntrinsics
from graspd.core.grasp_set import GRASP_ARRAY_LEN, GraspSet

from ..live_server import free_port, table_scene

CAMERA = CameraIntrinsics(640, 480, 616.0, 616.0, 320.0, 240.0)


def box_on_a_plane_depth(intrinsics: CameraIntrinsics = CAMERA) -> np.ndarray:
    """(H, W) uint16 millimetres: a table 0.7 m along the optical axis, which meets it 30 degrees
    off its normal, and the top face of a 6 cm box on it (its sides are left out), ray-cast
    per pixel and quantised to 1 mm."""
    v, u = np.mgrid[0:intrinsics.height, 0:intrinsics.width].astype(np.float64)
    rays = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy,
                     np.ones_like(u)], axis=-1)
    # The table is the plane n.x = d, n its unit normal towards the camera.
    tilt = np.deg2rad(30.0)
    normal = np.array([0.0, -np.sin(tilt), -np.cos(tilt)])
    d = normal @ np.array([0.0, 0.0, 0.7])
    z_table = d / (rays @ normal)
    # The box top is the table plane lifted by 6 cm, over an 8 x 8 cm patch around the centre.
    z_top = (d + 0.06) / (rays @ normal)
    top = rays * z_top[..., None]
    centre = np.array([0.0, 0.0, 0.7]) + 0.06 * normal
    offset = top - centre
    axis_u = np.array([1.0, 0.0, 0.0])
    axis_v = np.cross(normal, axis_u)
    on_box = (np.abs(offset @ axis_u) < 0.04) & (np.abs(offset @ axis_v) < 0.04)
    z = np.where(on_box, z_top, z_table)
    return np.round(z * 1000.0).astype(np.uint16)


def assert_ranked(grasps: GraspSet, most: int, least: int = 1) -> None:
    assert grasps.array.shape[1] == GRASP_ARRAY_LEN
    assert least <= len(grasps) <= most
    assert np.all(np.diff(grasps.scores) <= 0), "grasps must come back best first"
    assert np.isfinite(grasps.array).all()
    np.testing.assert_allclose(np.linalg.norm(grasps.approaches, axis=1), 1.0, atol=1e-4)


@pytest.fixture(scope="module")
def client(grasp_server):
    with GraspClient(grasp_server.target, timeout=60.0) as c:
        yield c


def test_detect_points_returns_ranked_grasps_and_echoes_the_request_id(client):
    # An untrained model's grasps may all collide with the scene: the tests that need grasps
    # back skip the collision check.
    detection = client.detect_points(table_scene(), top_k=20, collision=False, request_id="sdk-points-1")
    assert isinstance(detection, Detection)
    assert_ranked(detection.grasps, 20)
    assert detection.request_id == "sdk-points-1"
    assert detection.frame_id == "camera"
    assert detection.model_name == "tiny-server" and detection.model_version
    assert detection.timings_ms["total"] > 0
    # Grasps sit on the scene: the table is at z = 0.6 m, the boxes in front of it.
    assert np.all(np.abs(detection.grasps.translations[:, :2]) < 0.35)
    assert np.all((detection.grasps.translations[:, 2] > 0.4) & (detection.grasps.translations[:, 2] < 0.8))

    as_json = detection.to_json_dict()
    assert set(as_json) == {"grasps", "model", "timing_ms", "frame_id", "request_id"}
    assert len(as_json["grasps"]) == len(detection.grasps)
    assert as_json["grasps"][0]["score"] == pytest.approx(float(detection.grasps.scores[0]))

    checked = client.detect_points(table_scene(), top_k=20, request_id="sdk-points-2")
    assert_ranked(checked.grasps, 20, least=0)
    assert checked.request_id == "sdk-points-2" and checked.timings_ms["collision"] >= 0
    assert len(client.detect_points(table_scene(), top_k=20, collision=False, num_seeds=2,
                                    grasps_per_seed=1).grasps) <= 2


def test_camera_to_world_returns_world_frame_grasps(client):
    T = np.eye(4)
    T[:3, 3] = (1.0, 2.0, 3.0)
    detection = client.detect_points(table_scene(), top_k=5, camera_to_world=T, collision=False)
    assert detection.frame_id == "world"
    assert_ranked(detection.grasps, 5)
    assert np.all(np.abs(detection.grasps.translations - (1.0, 2.0, 3.6)) < 0.5)


def test_detect_depth_on_a_box_on_a_plane(client):
    depth = box_on_a_plane_depth()
    assert depth.shape == (480, 640) and depth.min() > 0
    detection = client.detect_depth(depth, CAMERA, depth_scale=1000.0, top_k=10, collision=False,
                                    request_id="sdk-depth")
    assert_ranked(detection.grasps, 10)
    assert detection.request_id == "sdk-depth" and detection.frame_id == "camera"
    assert np.all((detection.grasps.translations[:, 2] > 0.3) & (detection.grasps.translations[:, 2] < 1.5))

    metres = client.detect_depth(depth.astype(np.float32) / 1000.0, CAMERA, top_k=3, collision=False)
    assert_ranked(metres.grasps, 3)


def test_model_info_describes_the_models_gripper_and_limits(client):
    info = client.model_info()
    assert isinstance(info, pb.ModelInfo)
    kinds = {m.kind: m for m in info.models}
    assert kinds["grasp"].name == "tiny-server"
    assert info.gripper.max_width > 0 and info.gripper.height > 0
    assert info.limits.max_points > 0 and 0 < info.limits.default_max_grasps <= info.limits.max_grasps
    assert info.limits.max_seeds > 0
    assert info.server_version


def test_health_is_serving(client):
    assert client.health() == "SERVING"
    assert client.health("graspd.v1.GraspDetector") == "SERVING"


def test_nan_points_fail_locally_and_on_the_server(client):
    points = table_scene()
    points[7] = np.nan
    local = r"^point_cloud.xyz: 1 points are NaN or infinite \(first at index 7\)"
    with pytest.raises(ValueError, match=local):
        client.detect_points(points)
    # The same cloud packed by hand, past the local check, must be refused by the server.
    raw = pb.DetectGraspsRequest(point_cloud=pb.PointCloud(num_points=len(points),
                                                           xyz=points.astype("<f4").tobytes()))
    with pytest.raises(GraspdError) as caught:
        client.detect(raw)
    err = caught.value
    assert err.code == grpc.StatusCode.INVALID_ARGUMENT
    assert err.details.startswith("point_cloud.xyz:")
    assert str(err).startswith("INVALID_ARGUMENT: point_cloud.xyz:") and "\n" not in str(err)
    assert isinstance(err, RuntimeError)


def test_server_side_validation_names_the_field(client):
    with pytest.raises(GraspdError, match="^INVALID_ARGUMENT: max_gripper_width:"):
        client.detect_points(table_scene(), max_width=5.0)
    with pytest.raises(GraspdError, match="^INVALID_ARGUMENT: workspace: none of the"):
        client.detect_points(table_scene(), workspace=[[5, 5, 5], [6, 6, 6]])
    with pytest.raises(ValueError, match="^workspace: min.x > max.x"):
        client.detect_points(table_scene(), workspace=[[1, 0, 0], [0, 1, 1]])


def test_a_down_server_is_unavailable_quickly():
    start = time.monotonic()
    with GraspClient(f"127.0.0.1:{free_port()}", timeout=5.0) as down, pytest.raises(GraspdError) as caught:
        down.model_info()
    assert caught.value.code in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED)
    assert time.monotonic() - start < 6.0


def test_an_endless_or_very_long_timeout_is_no_deadline(grasp_server):
    # timeout=inf and 1e10 once failed at once with DEADLINE_EXCEEDED (grpc's deadline overflowed).
    with GraspClient(grasp_server.target, timeout=float("inf")) as endless:
        assert endless.health() == "SERVING"
        assert endless.model_info(timeout=1e10).models
        assert endless.health(timeout=1e300) == "SERVING"


@pytest.mark.parametrize("timeout", [-5, 0, float("nan"), "soon"])
def test_a_timeout_that_is_not_positive_is_a_value_error(grasp_server, timeout):
    with pytest.raises(ValueError, match="^timeout: must be a number of seconds > 0"):
        GraspClient(grasp_server.target, timeout=timeout)
    with GraspClient(grasp_server.target) as client, \
            pytest.raises(ValueError, match="^timeout: must be a number of seconds > 0"):
        client.health(timeout=timeout)


@pytest.mark.parametrize("token", ["two\nlines", "tab\there", "caf\u00e9"])
def test_a_token_no_header_can_carry_is_refused_at_construction(token):
    # A newline once reached grpc at call time: INTERNAL on every call.
    with pytest.raises(ValueError, match="^token: may hold only printable ASCII"):
        GraspClient("127.0.0.1:1", token=token)


def test_service_config_retries_unavailable_and_sets_the_lb_policy():
    config = json.loads(service_config(retries=2, load_balancing="round_robin"))
    assert config["loadBalancingConfig"] == [{"round_robin": {}}]
    (method,) = config["methodConfig"]
    assert {"service": "graspd.v1.GraspDetector"} in method["name"]
    assert {"service": "grpc.health.v1.Health"} in method["name"]
    assert method["retryPolicy"]["maxAttempts"] == 3
    assert method["retryPolicy"]["retryableStatusCodes"] == ["UNAVAILABLE"]
    assert "retryPolicy" not in json.loads(service_config(retries=0))["methodConfig"][0]
    with pytest.raises(ValueError, match="retries"):
        service_config(retries=9)
    with pytest.raises(ValueError, match="load_balancing"):
        GraspClient(load_balancing="random")


def test_bearer_token(start_server, tmp_path):
    token_file = tmp_path / "token"
    token_file.write_text("s3cret-token\n")
    server = start_server("--token-file", str(token_file))
    with GraspClient(server.target, timeout=30.0) as anonymous:
        assert anonymous.health() == "SERVING"  # probes cannot send headers
        with pytest.raises(GraspdError) as caught:
            anonymous.model_info()
        assert caught.value.code == grpc.StatusCode.UNAUTHENTICATED
    with GraspClient(server.target, timeout=30.0, token="wrong") as wrong, pytest.raises(GraspdError):
        wrong.model_info()
    with GraspClient(server.target, timeout=60.0, token="s3cret-token") as authorised:
        assert authorised.model_info().models
        assert_ranked(authorised.detect_points(table_scene(), top_k=3, collision=False).grasps, 3)


def _model_info_calls(metrics_url: str) -> float:
    from prometheus_client.parser import text_string_to_metric_families

    text = urllib.request.urlopen(metrics_url, timeout=10).read().decode()
    return sum(sample.value for family in text_string_to_metric_families(text) for sample in family.samples
               if sample.name == "graspd_requests_total" and sample.labels.get("rpc") == "GetModelInfo")


def test_round_robin_spreads_calls_over_every_address(grasp_server, start_server):
    servers = (grasp_server, start_server())
    target = "ipv4:" + ",".join(s.target for s in servers)

    def counts() -> list[float]:
        return [_model_info_calls(s.metrics_url) for s in servers]

    with GraspClient(target, load_balancing="round_robin", timeout=30.0) as client:
        # round_robin connects to each address on its own; until both are up, one gets every call.
        deadline = time.monotonic() + 30.0
        start = counts()
        while time.monotonic() < deadline and min(np.subtract(counts(), start)) == 0:
            client.model_info()
        before = counts()
        for _ in range(12):
            client.model_info()
    assert np.subtract(counts(), before).tolist() == [6.0, 6.0]


def test_tls_with_a_private_root(start_server, self_signed):
    key, cert = self_signed
    server = start_server("--tls-cert", str(cert), "--tls-key", str(key), wait=False)
    server.wait_serving(tls=cert)
    with GraspClient(server.target, tls=cert, timeout=30.0) as client:
        assert client.health() == "SERVING"
        assert client.model_info().models
    with GraspClient(server.target, timeout=5.0, retries=0) as plain, pytest.raises(GraspdError) as caught:
        plain.model_info()
    assert caught.value.code == grpc.StatusCode.UNAVAILABLE


def test_the_sdk_imports_without_torch_or_open3d():
    # A robot controller has numpy, grpcio and protobuf only: block the heavy packages.
    code = ("import sys\n"
            "class Block:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name.split('.')[0] in ('torch', 'open3d', 'PIL', 'scipy'):\n"
            "            raise ImportError(name + ' is blocked')\n"
            "sys.meta_path.insert(0, Block())\n"
            "import graspd.client.sdk, graspd.client.cli\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
