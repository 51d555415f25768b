"""A DetectGraspsRequest checked and decoded into numpy: every problem is an
errors.InvalidInputError whose message starts with the field's path (INVALID_ARGUMENT)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from graspd.client import wire
from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.core.camera import depth_to_points
from graspd.core.gripper import GripperSpec
from graspd.core.workspace import inside_box
from graspd.models.detector import GRASPS_PER_SEED
from graspd.models.sampling import NUM_SEEDS
from graspd.server.errors import InvalidInputError


@dataclass(frozen=True)
class InputLimits:
    max_points: int
    max_depth_pixels: int
    max_grasps: int
    default_max_grasps: int
    max_seeds: int
    max_range_m: float  # |x|, |y|, |z| of every point after the workspace crop, camera frame
    max_grasps_per_seed: int
    default_grasps_per_seed: int
    default_num_seeds: int

    def to_proto(self) -> pb.InputLimits:
        return pb.InputLimits(max_points=self.max_points, max_depth_pixels=self.max_depth_pixels,
                              max_grasps=self.max_grasps, default_max_grasps=self.default_max_grasps,
                              max_seeds=self.max_seeds, max_range_m=self.max_range_m,
                              max_grasps_per_seed=self.max_grasps_per_seed,
                              default_grasps_per_seed=self.default_grasps_per_seed,
                              default_num_seeds=self.default_num_seeds)


@dataclass(frozen=True)
class DetectInput:
    """points: (N, 3) float32 camera frame, inside the workspace; instance: (N,) int64 ids
    from the request's mask (0 = background), or None; keep_ids: instance ids to keep (empty =
    all); camera_to_world: 4x4 or None; max_width: metres, None = the gripper's; num_seeds:
    and grasps_per_seed: the request's or the limits' default (the
    detector's where none is given, as for the warm-up)."""

    points: np.ndarray
    instance: np.ndarray | None
    max_grasps: int
    min_score: float
    max_width: float | None
    collision_check: bool
    balanced: bool
    keep_ids: tuple[int, ...]
    camera_to_world: np.ndarray | None
    request_id: str
    input_points: int  # before the workspace crop, for metrics
    num_seeds: int = NUM_SEEDS
    grasps_per_seed: int = GRASPS_PER_SEED
    return_objects: bool = False


def decode_request(request: pb.DetectGraspsRequest, limits: InputLimits, gripper: GripperSpec) -> DetectInput:
    """Raises errors.InvalidInputError, its message starting with the field's path."""
    try:
        return _decode(request, limits, gripper)
    except ValueError as err:  # the wire conversions and the checks below name the field
        raise InvalidInputError(str(err)) from None


def _decode(request: pb.DetectGraspsRequest, limits: InputLimits, gripper: GripperSpec) -> DetectInput:
    kind = request.WhichOneof("input")
    if kind is None:
        raise ValueError("input: set point_cloud or depth_image")
    instance = None
    if kind == "point_cloud":
        if request.instance_mask:
            raise ValueError("instance_mask: only a depth_image input can carry a mask")
        points = wire.points_from_proto(request.point_cloud, max_points=limits.max_points)
    else:
        depth, intrinsics = wire.depth_from_proto(request.depth_image, max_pixels=limits.max_depth_pixels)
        points, pixels = depth_to_points(depth, intrinsics)
        if not len(points):
            image = request.depth_image
            if image.encoding == pb.DepthImage.UINT16 and np.frombuffer(image.data, "<u2").any():
                raise ValueError(f"depth_image.depth_scale: {image.depth_scale:g} units per metre puts "
                                 "every nonzero pixel beyond float32's range (no valid depth left)")
            raise ValueError("depth_image.data: no pixel holds a valid depth (all 0, NaN or inf)")
        mask = wire.mask_from_proto(request.instance_mask, intrinsics.shape)
        if mask is not None:
            instance = mask.reshape(-1)[pixels].astype(np.int64)
    input_points = len(points)

    if request.HasField("workspace"):
        inside = inside_box(points, wire.box_from_proto(request.workspace))
        if not inside.any():
            raise ValueError(f"workspace: none of the {len(points)} input points lies inside the box")
        points = points[inside]
        instance = None if instance is None else instance[inside]
    far = int((np.abs(points) > limits.max_range_m).any(axis=1).sum())
    if far:
        field = "point_cloud.points" if kind == "point_cloud" else "depth_image.data"
        raise ValueError(f"{field}: {far} points lie beyond {limits.max_range_m:g} m of the camera "
                         f"(the limit on each axis); crop them with a workspace box, or send "
                         f"no-return pixels as 0")

    max_grasps = request.max_grasps or limits.default_max_grasps
    if max_grasps > limits.max_grasps:
        raise ValueError(f"max_grasps: {max_grasps} exceeds the limit of {limits.max_grasps}")
    if request.num_seeds > limits.max_seeds:
        raise ValueError(f"num_seeds: {request.num_seeds} exceeds the limit of {limits.max_seeds}")
    if request.grasps_per_seed > limits.max_grasps_per_seed:
        raise ValueError(f"grasps_per_seed: {request.grasps_per_seed} exceeds the limit of "
                         f"{limits.max_grasps_per_seed} (no more angles fit 45 degrees apart)")
    if not (math.isfinite(request.min_score) and request.min_score >= 0):
        raise ValueError(f"min_score: must be a finite number >= 0, got {request.min_score}")
    max_width = None
    if request.max_gripper_width:
        width = request.max_gripper_width
        if not (math.isfinite(width) and 0 < width <= gripper.max_width + 1e-6):
            raise ValueError(f"max_gripper_width: {width} m is not in (0, {gripper.max_width}] "
                             f"(the server gripper {gripper.name!r})")
        max_width = float(width)
    camera_to_world = None
    if request.HasField("camera_to_world"):
        camera_to_world = wire.pose_from_proto(request.camera_to_world)
    min_score = float(request.min_score) if request.min_score > 0 else -math.inf  # 0 = keep all
    return DetectInput(points=points, instance=instance, max_grasps=int(max_grasps),
                       min_score=min_score, max_width=max_width,
                       collision_check=not request.disable_collision_detection,
                       balanced=request.balanced_sampling, keep_ids=tuple(request.keep_instance_ids),
                       camera_to_world=camera_to_world, request_id=request.request_id,
                       input_points=input_points, num_seeds=request.num_seeds or limits.default_num_seeds,
                       grasps_per_seed=request.grasps_per_seed or limits.default_grasps_per_seed,
                       return_objects=request.return_objects)

