"""Conversions between numpy / graspd.client types and the graspd.v1 wire messages.

numpy and protobuf only (no grpc), so the SDK, the server and tests share one definition.
Every ``*_from_proto`` validates what a remote peer sent and raises ``ValueError`` whose
message starts with the offending field's path, e.g.
``point_cloud.xyz: 1199 bytes is not num_points x 12 = 1200``; the server maps these to
INVALID_ARGUMENT. Binary arrays are little-endian, row-major (protos/graspd/v1/graspd.proto).
"""

from __future__ import annotations

import re
from collections.abc import Iterable

import numpy as np

from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.client.segments import Segment
from graspd.core.camera import CameraIntrinsics
from graspd.core.grasp_set import (
    GraspSet,
    quaternion_xyzw_to_rotation,
    rotation_to_quaternion_xyzw,
)

_XYZ = np.dtype("<f4")
_F32 = np.dtype("<f4")
_U16 = np.dtype("<u2")
DEFAULT_DEPTH_SCALE = 1000.0  # uint16 depth units per metre: millimetres, as RealSense
# A camera pose further than this from the world origin is a unit or encoding error (a robot
# cell spans metres; float32 grasp poses lose millimetres beyond ~10 km).
MAX_POSE_OFFSET_M = 1e4

__all__ = [
    "DEFAULT_DEPTH_SCALE",
    "box_from_proto",
    "box_to_proto",
    "depth_from_proto",
    "depth_to_proto",
    "grasps_from_proto",
    "grasps_to_proto",
    "mask_from_proto",
    "mask_to_proto",
    "points_from_proto",
    "points_to_proto",
    "pose_from_proto",
    "pose_to_proto",
    "rgb_from_proto",
]


# -- grasps ----------------------------------------------------------------------------------
def grasps_to_proto(grasps: GraspSet) -> list[pb.Grasp]:
    """One ``Grasp`` per row, in the set's order (sort first for a ranked response)."""
    rows = grasps.array.astype(np.float64).tolist()  # python floats: exact for float32 values
    quats = rotation_to_quaternion_xyzw(grasps.rotations).astype(np.float64).tolist()
    holder = pb.DetectGraspsResponse()  # fields set in place: 0.6x the time of nested constructors
    for row, q in zip(rows, quats, strict=True):
        g = holder.grasps.add(score=row[0], width=row[1], height=row[2], depth=row[3], object_id=int(row[16]))
        g.position.x, g.position.y, g.position.z = row[13], row[14], row[15]
        g.orientation.x, g.orientation.y, g.orientation.z, g.orientation.w = q
        g.approach.x, g.approach.y, g.approach.z = row[4], row[7], row[10]  # column 0 of row-major R
        g.closing.x, g.closing.y, g.closing.z = row[5], row[8], row[11]  # column 1
    return list(holder.grasps)


def grasps_from_proto(grasps: Iterable[pb.Grasp], field: str = "grasps") -> GraspSet:
    """The inverse of grasps_to_proto. The orientation is authoritative; approach and closing
    are ignored. Scalars and positions round-trip exactly, rotations to float32 rounding."""
    grasps = list(grasps)
    n = len(grasps)
    fields = np.array([(g.score, g.width, g.height, g.depth, g.position.x, g.position.y, g.position.z,
                        g.orientation.x, g.orientation.y, g.orientation.z, g.orientation.w) for g in grasps],
                      dtype=np.float64).reshape(n, 11)  # one array from lists: 0.5x the row-by-row fill
    scalars, t, q = fields[:, :4].astype(np.float32), fields[:, 4:7], fields[:, 7:]
    ids = np.array([g.object_id for g in grasps], dtype=np.int64)
    checks = [(name, scalars[:, j:j + 1]) for j, name in enumerate(("score", "width", "height", "depth"))]
    for name, values in [*checks, ("position", t), ("orientation", q)]:
        bad = ~np.isfinite(values).all(axis=1)
        if bad.any():
            raise ValueError(f"{field}[{int(np.flatnonzero(bad)[0])}].{name}: NaN or infinite value")
    norms = np.linalg.norm(q, axis=1)
    if n and (norms < 1e-6).any():
        raise ValueError(f"{field}[{int(np.flatnonzero(norms < 1e-6)[0])}].orientation: zero quaternion")
    rotations = quaternion_xyzw_to_rotation(q) if n else np.zeros((0, 3, 3), dtype=np.float32)
    return GraspSet.from_components(t, rotations, widths=scalars[:, 1], depths=scalars[:, 3],
                                    scores=scalars[:, 0], heights=scalars[:, 2], object_ids=ids)


# -- point clouds ----------------------------------------------------------------------------
def points_to_proto(points: np.ndarray, rgb: np.ndarray | None = None,
                    max_points: int | None = None) -> pb.PointCloud:
    """points: (N, 3) camera-frame metres; rgb: optional (N, 3) uint8."""
    xyz = np.asarray(points)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"point_cloud.xyz: points must be (N, 3), got {xyz.shape}")
    xyz = np.ascontiguousarray(xyz, dtype=_XYZ)
    _check_points(xyz, "point_cloud", max_points)
    cloud = pb.PointCloud(num_points=len(xyz), xyz=xyz.tobytes())
    if rgb is not None:
        colours = np.asarray(rgb)
        if colours.shape != xyz.shape:
            raise ValueError(f"point_cloud.rgb: colours must be {xyz.shape}, got {colours.shape}")
        if colours.dtype != np.uint8:
            raise ValueError(f"point_cloud.rgb: colours must be uint8, got {colours.dtype}")
        cloud.rgb = np.ascontiguousarray(colours).tobytes()
    return cloud


def points_from_proto(cloud: pb.PointCloud, max_points: int | None = None,
                      field: str = "point_cloud") -> np.ndarray:
    """(N, 3) float32 camera-frame points, validated; a new writable array."""
    n = cloud.num_points
    if n == 0:
        raise ValueError(f"{field}.num_points: 0 points; at least one is required")
    if max_points is not None and n > max_points:
        raise ValueError(f"{field}.num_points: {n} points exceeds the limit of {max_points}")
    expected = n * 3 * _XYZ.itemsize
    if len(cloud.xyz) != expected:
        raise ValueError(f"{field}.xyz: {len(cloud.xyz)} bytes is not num_points x 12 = {expected}")
    if len(cloud.rgb) not in (0, n * 3):
        raise ValueError(f"{field}.rgb: {len(cloud.rgb)} bytes is neither 0 nor num_points x 3 = {n * 3}")
    xyz = np.frombuffer(cloud.xyz, dtype=_XYZ).reshape(n, 3).astype(np.float32)
    _check_points(xyz, field, max_points)
    return xyz


def rgb_from_proto(cloud: pb.PointCloud, field: str = "point_cloud") -> np.ndarray | None:
    """(N, 3) uint8 colours, or None when the cloud carries none."""
    if not cloud.rgb:
        return None
    n = cloud.num_points
    if len(cloud.rgb) != n * 3:
        raise ValueError(f"{field}.rgb: {len(cloud.rgb)} bytes is neither 0 nor num_points x 3 = {n * 3}")
    return np.frombuffer(cloud.rgb, dtype=np.uint8).reshape(n, 3).copy()


def _check_points(xyz: np.ndarray, field: str, max_points: int | None) -> None:
    if len(xyz) == 0:
        raise ValueError(f"{field}.num_points: 0 points; at least one is required")
    if max_points is not None and len(xyz) > max_points:
        raise ValueError(f"{field}.num_points: {len(xyz)} points exceeds the limit of {max_points}")
    bad = ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        raise ValueError(f"{field}.xyz: {int(bad.sum())} points are NaN or infinite "
                         f"(first at index {int(np.flatnonzero(bad)[0])})")


# -- depth images ----------------------------------------------------------------------------
def depth_to_proto(depth: np.ndarray, intrinsics: CameraIntrinsics,
                   depth_scale: float = DEFAULT_DEPTH_SCALE) -> pb.DepthImage:
    """depth: (H, W) uint16 (raw units, ``depth_scale`` per metre) or float32/float64 metres."""
    depth = np.asarray(depth)
    if depth.shape != intrinsics.shape:
        raise ValueError(f"depth_image.data: depth image is {depth.shape}, intrinsics expect "
                         f"{intrinsics.shape}")
    msg = pb.DepthImage(width=intrinsics.width, height=intrinsics.height,
                        intrinsics=pb.Intrinsics(fx=float(intrinsics.fx), fy=float(intrinsics.fy),
                                                 cx=float(intrinsics.cx), cy=float(intrinsics.cy)))
    if depth.dtype == np.uint16:
        if not (np.isfinite(depth_scale) and depth_scale > 0):
            raise ValueError(f"depth_image.depth_scale: must be a positive number, got {depth_scale!r}")
        msg.encoding = pb.DepthImage.UINT16
        msg.depth_scale = float(depth_scale)
        msg.data = np.ascontiguousarray(depth, dtype=_U16).tobytes()
    elif depth.dtype in (np.float32, np.float64):
        msg.encoding = pb.DepthImage.FLOAT32
        msg.data = np.ascontiguousarray(depth, dtype=_F32).tobytes()
    else:
        raise ValueError(f"depth_image.data: depth must be uint16 or float32 metres, got {depth.dtype}")
    return msg


def depth_from_proto(image: pb.DepthImage, max_pixels: int | None = None,
                     field: str = "depth_image") -> tuple[np.ndarray, CameraIntrinsics]:
    """(H, W) float32 depth in metres (0 or NaN = no return) and the validated intrinsics."""
    w, h = image.width, image.height
    for name, value in (("width", w), ("height", h)):
        if value == 0:
            raise ValueError(f"{field}.{name}: must be a positive number of pixels, got 0")
    if max_pixels is not None and w * h > max_pixels:
        raise ValueError(f"{field}.width: {w} x {h} = {w * h} pixels exceeds the limit of {max_pixels}")
    if not image.HasField("intrinsics"):
        raise ValueError(f"{field}.intrinsics: missing")
    intrinsics = _intrinsics_from_proto(image, field)
    if image.encoding == pb.DepthImage.UINT16:
        dtype, name = _U16, "2"
    elif image.encoding == pb.DepthImage.FLOAT32:
        dtype, name = _F32, "4"
    else:
        raise ValueError(f"{field}.encoding: unknown value {image.encoding}")
    expected = w * h * dtype.itemsize
    if len(image.data) != expected:
        raise ValueError(f"{field}.data: {len(image.data)} bytes is not height x width x {name} = {expected}")
    raw = np.frombuffer(image.data, dtype=dtype).reshape(h, w)
    if image.encoding == pb.DepthImage.UINT16:
        scale = image.depth_scale
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"{field}.depth_scale: must be a positive number of units per metre "
                             f"for UINT16, got {scale!r}")
        depth = (raw.astype(np.float32) / np.float32(scale)).astype(np.float32)
    else:
        depth = raw.astype(np.float32)
    return depth, intrinsics


_INTRINSICS_FIELD = re.compile(r"CameraIntrinsics\.(\w+) (.*)")


def _intrinsics_from_proto(image: pb.DepthImage, field: str) -> CameraIntrinsics:
    k = image.intrinsics
    try:
        return CameraIntrinsics(int(image.width), int(image.height), k.fx, k.fy, k.cx, k.cy)
    except ValueError as err:
        match = _INTRINSICS_FIELD.match(str(err))
        if match is None:
            raise ValueError(f"{field}.intrinsics: {err}") from err
        name, reason = match.groups()
        path = f"{field}.{name}" if name in ("width", "height") else f"{field}.intrinsics.{name}"
        raise ValueError(f"{path}: {reason}") from err


# -- instance masks, boxes and poses --------------------------------------------------------
def mask_to_proto(mask: np.ndarray) -> bytes:
    """(H, W) instance ids 0..255 (0 = background) -> DetectGraspsRequest.instance_mask."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"instance_mask: mask must be (H, W), got {mask.shape}")
    if mask.dtype != np.uint8:
        if mask.size and (mask.min() < 0 or mask.max() > 255):
            raise ValueError("instance_mask: instance ids must lie in 0..255")
        mask = mask.astype(np.uint8)
    return np.ascontiguousarray(mask).tobytes()


def mask_from_proto(data: bytes, shape: tuple[int, int], field: str = "instance_mask") -> np.ndarray | None:
    """(H, W) uint8 instance ids, or None when ``data`` is empty; shape is the depth image's."""
    if not data:
        return None
    h, w = shape
    if len(data) != h * w:
        raise ValueError(f"{field}: {len(data)} bytes is not height x width = {h * w}")
    return np.frombuffer(data, dtype=np.uint8).reshape(h, w).copy()


def box_to_proto(box: np.ndarray, field: str = "workspace") -> pb.Box:
    """(2, 3) metres, rows min and max corner -> Box."""
    b = np.asarray(box, dtype=np.float64)
    if b.shape != (2, 3):
        raise ValueError(f"{field}: box must be (2, 3), rows min and max, got {b.shape}")
    (x0, y0, z0), (x1, y1, z1) = _check_box(b, field).tolist()
    return pb.Box(min=pb.Vec3(x=x0, y=y0, z=z0), max=pb.Vec3(x=x1, y=y1, z=z1))


def box_from_proto(box: pb.Box, field: str = "workspace") -> np.ndarray:
    """Box -> (2, 3) float64 min and max corners, validated."""
    return _check_box(np.array([[box.min.x, box.min.y, box.min.z], [box.max.x, box.max.y, box.max.z]]), field)


def _check_box(b: np.ndarray, field: str) -> np.ndarray:
    if not np.isfinite(b).all():
        raise ValueError(f"{field}: NaN or infinite corner")
    if (b[0] > b[1]).any():
        axis = "xyz"[int(np.flatnonzero(b[0] > b[1])[0])]
        raise ValueError(f"{field}: min.{axis} > max.{axis}: the box is empty")
    return b


def segments_to_proto(segments: Iterable[Segment]) -> list[pb.DetectedObject]:
    out = []
    for s in segments:
        x, y, z = (float(v) for v in s.centroid)
        out.append(pb.DetectedObject(id=s.id, num_points=s.num_points, centroid=pb.Vec3(x=x, y=y, z=z),
                                     bounds=box_to_proto(np.stack([s.min_corner, s.max_corner]), "objects")))
    return out


def segments_from_proto(objects: Iterable[pb.DetectedObject]) -> tuple[Segment, ...]:
    out = []
    for o in objects:
        bounds = box_from_proto(o.bounds, "objects")
        out.append(Segment(int(o.id), int(o.num_points), np.array([o.centroid.x, o.centroid.y, o.centroid.z]),
                           bounds[0], bounds[1]))
    return tuple(out)


def pose_to_proto(T: np.ndarray) -> pb.Pose:
    """4x4 rigid transform (target <- source) -> Pose."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"pose: transform must be 4x4, got {T.shape}")
    # The nearest rotation first (SVD): a caller's matrix may carry rounding or scale.
    u, _, vt = np.linalg.svd(T[:3, :3])
    R = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    x, y, z, w = (float(v) for v in rotation_to_quaternion_xyzw(R, dtype=np.float64)[0])
    return pb.Pose(position=pb.Vec3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
                   orientation=pb.Quaternion(x=x, y=y, z=z, w=w))


def pose_from_proto(pose: pb.Pose, field: str = "camera_to_world") -> np.ndarray:
    """Pose -> 4x4 float64 rigid transform."""
    p, o = pose.position, pose.orientation
    t = np.array([p.x, p.y, p.z])
    q = np.array([o.x, o.y, o.z, o.w])
    if not np.isfinite(t).all():
        raise ValueError(f"{field}.position: NaN or infinite value")
    if np.abs(t).max() > MAX_POSE_OFFSET_M:
        raise ValueError(f"{field}.position: {np.abs(t).max():g} m exceeds the limit of "
                         f"{MAX_POSE_OFFSET_M:g} m")
    if not np.isfinite(q).all():
        raise ValueError(f"{field}.orientation: NaN or infinite value")
    scale = np.abs(q).max()  # normalise in two steps: |q| itself overflows for q ~ 1e308
    q = q / scale if scale > 0 else q
    norm = np.linalg.norm(q)
    if not scale > 0 or norm * scale < 1e-6:
        raise ValueError(f"{field}.orientation: zero quaternion")
    T = np.eye(4)
    T[:3, :3] = quaternion_xyzw_to_rotation(q, dtype=np.float64)[0]  # q is scaled to <= 1: no overflow
    T[:3, 3] = t
    return T


