"""graspd.client.wire: exact round trips, field-naming validation errors, and checked-in protos."""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.client.wire import (
    box_to_proto,
    depth_from_proto,
    depth_to_proto,
    grasps_from_proto,
    grasps_to_proto,
    mask_from_proto,
    mask_to_proto,
    points_from_proto,
    points_to_proto,
    pose_from_proto,
    pose_to_proto,
    rgb_from_proto,
)
from graspd.core.camera import REALSENSE_D435, CameraIntrinsics
from graspd.core.grasp_set import GraspSet, quaternion_xyzw_to_rotation

REPO = Path(__file__).resolve().parents[2]
SMALL = CameraIntrinsics(8, 6, 5.0, 5.5, 3.5, 2.5)


def _random_grasps(n: int, seed: int = 0) -> GraspSet:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return GraspSet.from_components(
        rng.uniform(-0.5, 0.5, (n, 3)), quaternion_xyzw_to_rotation(q),
        widths=rng.uniform(0.0, 0.1, n), depths=rng.uniform(0.01, 0.04, n),
        scores=rng.uniform(0, 1, n), heights=0.02, object_ids=rng.integers(-1, 40, n))


def _cloud_bytes(msg: pb.PointCloud) -> pb.PointCloud:
    return pb.PointCloud.FromString(msg.SerializeToString())


# -- grasps ----------------------------------------------------------------------------------
def test_grasps_round_trip_through_serialisation():
    grasps = _random_grasps(64)
    response = pb.DetectGraspsResponse(grasps=grasps_to_proto(grasps))
    back = grasps_from_proto(pb.DetectGraspsResponse.FromString(response.SerializeToString()).grasps)
    a, b = grasps.array, back.array
    for cols in (slice(0, 4), slice(13, 16), slice(16, 17)):  # scalars, position, object id
        np.testing.assert_array_equal(b[:, cols], a[:, cols])
    np.testing.assert_allclose(back.rotations, grasps.rotations, atol=2e-6)
    np.testing.assert_array_equal(back.object_ids, grasps.object_ids)


def test_grasp_axes_and_quaternion_match_the_rotation():
    grasps = _random_grasps(5, seed=1)
    msgs = grasps_to_proto(grasps)
    for g, r, q in zip(msgs, grasps.rotations, grasps.quaternions_xyzw, strict=True):
        np.testing.assert_array_equal([g.approach.x, g.approach.y, g.approach.z], r[:, 0])
        np.testing.assert_array_equal([g.closing.x, g.closing.y, g.closing.z], r[:, 1])
        np.testing.assert_array_equal([g.orientation.x, g.orientation.y, g.orientation.z,
                                       g.orientation.w], q)


def test_empty_grasps_round_trip():
    assert grasps_to_proto(GraspSet()) == []
    assert len(grasps_from_proto([])) == 0


@pytest.mark.parametrize(("mutate", "field"), [
    (lambda g: setattr(g.orientation, "w", 0.0) or [setattr(g.orientation, c, 0.0) for c in "xyz"],
     "grasps[2].orientation: zero quaternion"),
    (lambda g: setattr(g.position, "y", float("nan")), "grasps[2].position: NaN or infinite"),
    (lambda g: setattr(g, "score", float("inf")), "grasps[2].score: NaN or infinite"),
    (lambda g: setattr(g, "width", float("nan")), "grasps[2].width: NaN or infinite"),
])
def test_bad_grasps_name_the_field(mutate, field):
    msgs = grasps_to_proto(_random_grasps(4))
    mutate(msgs[2])
    with pytest.raises(ValueError, match=r"^" + field.replace("[", r"\[").replace("]", r"\]")):
        grasps_from_proto(msgs)


# -- point clouds ----------------------------------------------------------------------------
def test_points_round_trip_exactly_with_colours():
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(100, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, (100, 3), dtype=np.uint8)
    msg = _cloud_bytes(points_to_proto(pts, rgb))
    assert msg.num_points == 100 and len(msg.xyz) == 1200
    np.testing.assert_array_equal(points_from_proto(msg), pts)
    np.testing.assert_array_equal(rgb_from_proto(msg), rgb)
    assert rgb_from_proto(points_to_proto(pts)) is None
    assert msg.xyz[:4] == pts[0, 0].astype("<f4").tobytes()  # little-endian on the wire


def _bad_cloud(**fields) -> pb.PointCloud:
    msg = points_to_proto(np.ones((100, 3), dtype=np.float32))
    for name, value in fields.items():
        setattr(msg, name, value)
    return msg


@pytest.mark.parametrize(("msg", "limit", "message"), [
    (_bad_cloud(xyz=b"\0" * 1199), None, "point_cloud.xyz: 1199 bytes is not num_points x 12 = 1200"),
    (_bad_cloud(num_points=0, xyz=b""), None, "point_cloud.num_points: 0 points"),
    (_bad_cloud(), 99, "point_cloud.num_points: 100 points exceeds the limit of 99"),
    (_bad_cloud(rgb=b"\0" * 299), None, "point_cloud.rgb: 299 bytes"),
    (_bad_cloud(xyz=np.full((100, 3), np.nan, "<f4").tobytes()), None,
     "point_cloud.xyz: 100 points are NaN or infinite"),
])
def test_bad_clouds_name_the_field(msg, limit, message):
    with pytest.raises(ValueError, match="^" + message):
        points_from_proto(msg, max_points=limit)


def test_points_to_proto_rejects_bad_arrays():
    with pytest.raises(ValueError, match=r"^point_cloud.xyz: points must be \(N, 3\)"):
        points_to_proto(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="^point_cloud.xyz: 1 points are NaN or infinite"):
        points_to_proto(np.array([[0, 0, 1], [np.inf, 0, 1]]))
    with pytest.raises(ValueError, match="^point_cloud.num_points: 0 points"):
        points_to_proto(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="^point_cloud.rgb: colours must be uint8"):
        points_to_proto(np.zeros((2, 3)), rgb=np.zeros((2, 3)))


# -- depth images ----------------------------------------------------------------------------
def test_depth_uint16_and_float32_round_trip():
    rng = np.random.default_rng(3)
    raw = rng.integers(0, 2000, SMALL.shape, dtype=np.uint16)
    msg = pb.DepthImage.FromString(depth_to_proto(raw, SMALL, depth_scale=1000.0).SerializeToString())
    assert msg.encoding == pb.DepthImage.UINT16 and len(msg.data) == 8 * 6 * 2
    depth, k = depth_from_proto(msg)
    assert k == SMALL and depth.dtype == np.float32
    np.testing.assert_array_equal(depth, raw.astype(np.float32) / np.float32(1000.0))

    metres = rng.uniform(0.3, 1.0, SMALL.shape).astype(np.float32)
    metres[0, 0] = np.nan
    depth, k = depth_from_proto(depth_to_proto(metres, SMALL))
    assert k == SMALL
    np.testing.assert_array_equal(depth, metres)


def test_depth_message_of_a_real_camera_size():
    msg = depth_to_proto(np.zeros(REALSENSE_D435.shape, np.uint16), REALSENSE_D435)
    assert (msg.width, msg.height, msg.depth_scale) == (640, 480, 1000.0)
    with pytest.raises(ValueError, match="^depth_image.width: 640 x 480 = 307200 pixels exceeds"):
        depth_from_proto(msg, max_pixels=640 * 479)


def _bad_depth(**changes) -> pb.DepthImage:
    msg = depth_to_proto(np.ones(SMALL.shape, np.uint16), SMALL)
    for name, value in changes.items():
        if name in ("fx", "fy", "cx", "cy"):
            setattr(msg.intrinsics, name, value)
        else:
            setattr(msg, name, value)
    return msg


def _no_intrinsics() -> pb.DepthImage:
    msg = _bad_depth()
    msg.ClearField("intrinsics")
    return msg


@pytest.mark.parametrize(("msg", "message"), [
    (_bad_depth(data=b"\0" * 95), "depth_image.data: 95 bytes is not height x width x 2 = 96"),
    (_bad_depth(encoding=pb.DepthImage.FLOAT32),
     "depth_image.data: 96 bytes is not height x width x 4 = 192"),
    (_bad_depth(depth_scale=0.0), "depth_image.depth_scale: must be a positive"),
    (_bad_depth(width=0), "depth_image.width: must be a positive"),
    (_bad_depth(encoding=7), "depth_image.encoding: unknown value 7"),
    (_bad_depth(fx=0.0), r"depth_image.intrinsics.fx: must be a focal length in \[1, 1e\+06\] pixels"),
    (_bad_depth(fy=float("nan")), "depth_image.intrinsics.fy: must be a focal length in"),
    (_bad_depth(fx=1e-308), "depth_image.intrinsics.fx: must be a focal length in"),  # an absurd camera
    (_bad_depth(cx=8.0), r"depth_image.intrinsics.cx: must lie inside the image \[0, 8\)"),
    (_bad_depth(cy=-1.0), "depth_image.intrinsics.cy: must lie inside"),
    (_no_intrinsics(), "depth_image.intrinsics: missing"),
])
def test_bad_depth_images_name_the_field(msg, message):
    with pytest.raises(ValueError, match="^" + message):
        depth_from_proto(msg)


def test_depth_to_proto_rejects_bad_arrays():
    with pytest.raises(ValueError, match="^depth_image.data: depth image is"):
        depth_to_proto(np.zeros((5, 8), np.uint16), SMALL)
    with pytest.raises(ValueError, match="^depth_image.data: depth must be uint16 or float32"):
        depth_to_proto(np.zeros(SMALL.shape, np.int32), SMALL)
    with pytest.raises(ValueError, match="^depth_image.depth_scale"):
        depth_to_proto(np.zeros(SMALL.shape, np.uint16), SMALL, depth_scale=-1.0)


# -- masks, poses, requests ------------------------------------------------------------------
def test_mask_and_pose_round_trip():
    mask = np.arange(48, dtype=np.uint8).reshape(SMALL.shape)
    np.testing.assert_array_equal(mask_from_proto(mask_to_proto(mask), SMALL.shape), mask)
    assert mask_from_proto(b"", SMALL.shape) is None
    with pytest.raises(ValueError, match="^instance_mask: 47 bytes is not height x width = 48"):
        mask_from_proto(mask_to_proto(mask)[:-1], SMALL.shape)

    T = np.eye(4)
    T[:3, :3] = quaternion_xyzw_to_rotation(np.array([[0.1, -0.7, 0.3, 0.5]]))[0]
    T[:3, 3] = (0.4, -0.2, 0.9)
    np.testing.assert_allclose(pose_from_proto(pose_to_proto(T)), T, atol=1e-6)
    bad = pose_to_proto(T)
    bad.orientation.CopyFrom(pb.Quaternion())
    with pytest.raises(ValueError, match="^camera_to_world.orientation: zero quaternion"):
        pose_from_proto(bad)


@pytest.mark.parametrize("box, message", [
    (np.zeros(3), r"^workspace: box must be \(2, 3\)"),
    ([[0, 0, 0], [1, np.nan, 1]], "^workspace: NaN or infinite corner"),
    ([[0, 0.5, 0], [1, 0.4, 1]], r"^workspace: min.y > max.y"),
])
def test_box_to_proto_keeps_the_corners_and_names_bad_boxes(box, message):
    msg = box_to_proto([[-0.2, -0.1, 0.3], [0.2, 0.1, 0.9]])
    corners = (msg.min.x, msg.min.y, msg.min.z, msg.max.x, msg.max.y, msg.max.z)
    assert corners == (-0.2, -0.1, 0.3, 0.2, 0.1, 0.9)
    with pytest.raises(ValueError, match=message):
        box_to_proto(box)


def test_request_defaults_mean_collision_detection_on_and_no_optional_fields():
    request = pb.DetectGraspsRequest(point_cloud=points_to_proto(np.ones((3, 3))))
    assert request.WhichOneof("input") == "point_cloud"
    assert not request.disable_collision_detection
    assert not request.HasField("camera_to_world") and not request.HasField("workspace")
    request.depth_image.CopyFrom(depth_to_proto(np.zeros(SMALL.shape, np.uint16), SMALL))
    assert request.WhichOneof("input") == "depth_image"


# -- generated code --------------------------------------------------------------------------
def test_checked_in_protos_match_a_fresh_generation(tmp_path):
    if importlib.util.find_spec("grpc_tools") is None:
        pytest.skip("grpcio-tools is not installed (pip install graspd[dev])")
    if shutil.which("bash") is None:
        pytest.skip("bash is needed to run tools/gen_protos.sh")
    env = dict(os.environ, PYTHON=sys.executable)
    subprocess.run(["bash", str(REPO / "tools" / "gen_protos.sh"), str(tmp_path)], check=True, env=env,
                   capture_output=True, timeout=120)
    checked_in = REPO / "client" / "proto" / "graspd" / "v1"
    for name in ("graspd_pb2.py", "graspd_pb2.pyi", "graspd_pb2_grpc.py"):
        fresh = (tmp_path / "graspd" / "v1" / name).read_bytes()
        assert fresh == (checked_in / name).read_bytes(), (
            f"client/proto/graspd/v1/{name} is stale: run tools/gen_protos.sh")


def test_grpc_module_imports_inside_graspd_client():
    pytest.importorskip("grpc")
    from graspd.client.proto.graspd.v1 import graspd_pb2_grpc

    assert graspd_pb2_grpc.graspd_dot_v1_dot_graspd__pb2 is pb  # one module, one descriptor pool entry
    assert hasattr(graspd_pb2_grpc, "GraspDetectorStub")
    assert hasattr(graspd_pb2_grpc, "add_GraspDetectorServicer_to_server")


def test_pose_limits_and_huge_quaternions() -> None:
    # Components near the float limit: |q| overflows, so a one-step normalisation gave identity.
    huge = pb.Pose(orientation=pb.Quaternion(x=1e308, y=1e308, z=0, w=0))
    plain = pb.Pose(orientation=pb.Quaternion(x=1, y=1, z=0, w=0))
    np.testing.assert_allclose(pose_from_proto(huge), pose_from_proto(plain), atol=1e-12)
    assert not np.allclose(pose_from_proto(plain)[:3, :3], np.eye(3))
    far = pb.Pose(position=pb.Vec3(x=1e308, y=1e308, z=1e308), orientation=pb.Quaternion(w=1))
    with pytest.raises(ValueError, match=r"^camera_to_world.position: 1e\+308 m exceeds the limit"):
        pose_from_proto(far)
