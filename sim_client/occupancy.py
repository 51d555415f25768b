"""What one depth image cannot see: the space behind its observed surfaces, as voxels.

A single view shows the front of each object; its back lies somewhere in the camera's
shadow behind that surface. A planning scene of the observed points alone lets a hand plan
through the unseen backs of bottles, boxes and pitchers. The shadow model counts a voxel
above the table as occupied when it lies behind the surface seen along its camera ray, by
more than ``surface_margin`` (the depth noise, so that the surface itself stays the cloud's)
and by at most ``shadow_depth``: a bounded depth, since everything further behind would also
close the free space between objects that a gripper needs. Pixels without a return say
nothing (free). With several views a voxel is occupied where one view's shadow holds it and
no view sees through it (a ray that passes it in front of its surface says it is free): the
free / occupied / unknown split that TSDF fusion (VGN) makes, with unknown taken as occupied
near surfaces.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from graspd.core.camera import CameraIntrinsics
from graspd.core.transforms import transform_points

TABLE_CLEARANCE = 0.005  # m: voxels lower than this are the table's, which the planning scene holds


@dataclass(frozen=True)
class ShadowConfig:
    """shadow_depth: how far behind an observed surface the unseen space counts as occupied (m);
    surface_margin: the depth noise the shadow starts behind (m); voxel_size: its edge (m)."""

    shadow_depth: float = 0.04
    surface_margin: float = 0.006
    voxel_size: float = 0.005

    def __post_init__(self) -> None:
        for name in ("shadow_depth", "surface_margin", "voxel_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and value > 0):
                raise ValueError(f"ShadowConfig.{name} must be a positive number, got {value!r}")
        if self.surface_margin >= self.shadow_depth:
            raise ValueError(f"ShadowConfig.surface_margin ({self.surface_margin}) must be smaller than "
                             f"shadow_depth ({self.shadow_depth})")


class DepthView(NamedTuple):
    """One depth image: (H, W) metres along the camera z axis (0 = no return), its intrinsics
    and T_world_cam (4, 4)."""

    depth: np.ndarray
    intrinsics: CameraIntrinsics
    T_world_cam: np.ndarray


def shadow_voxels(views: Sequence[DepthView], surface_points_world: np.ndarray,
                  config: ShadowConfig = ShadowConfig()) -> np.ndarray:
    """(M, 3) float64 world-frame centres of the voxels the cameras' shadows hide (module docstring).

    surface_points_world: the observed points above the table (world frame, z up, table top
    at z = 0) whose shadows are wanted: the grid spans their box grown by ``shadow_depth``.
    """
    points = np.asarray(surface_points_world, dtype=np.float64).reshape(-1, 3)
    if not len(points) or not len(views):
        return np.zeros((0, 3))
    v = config.voxel_size
    lo = points.min(axis=0) - config.shadow_depth
    hi = points.max(axis=0) + config.shadow_depth
    lo[2] = TABLE_CLEARANCE
    hi[2] = points[:, 2].max()
    axes = [lo[k] + v * (np.arange(max(1, int(np.ceil((hi[k] - lo[k]) / v)))) + 0.5) for k in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    hidden = np.zeros(len(centres), dtype=bool)
    free = np.zeros(len(centres), dtype=bool)
    for view in views:
        behind = _behind_surface(view, centres)  # NaN where the view says nothing
        hidden |= (behind > config.surface_margin) & (behind <= config.shadow_depth)
        free |= behind < -config.surface_margin
    return centres[hidden & ~free]


def _behind_surface(view: DepthView, centres: np.ndarray) -> np.ndarray:
    """(M,) how far (m) each world point lies behind the surface its camera ray meets; NaN
    outside the image or where the ray has no return."""
    T_cam_world = np.linalg.inv(np.asarray(view.T_world_cam, dtype=np.float64))
    cam = transform_points(T_cam_world, centres)
    z = cam[:, 2]
    in_front = z > 1e-6
    u = np.full(len(cam), -1, dtype=np.int64)
    row = np.full(len(cam), -1, dtype=np.int64)
    intrinsics = view.intrinsics
    u[in_front] = np.round(intrinsics.fx * cam[in_front, 0] / z[in_front] + intrinsics.cx).astype(np.int64)
    row[in_front] = np.round(intrinsics.fy * cam[in_front, 1] / z[in_front] + intrinsics.cy).astype(np.int64)
    h, w = view.depth.shape
    seen = in_front & (u >= 0) & (u < w) & (row >= 0) & (row < h)
    surface = np.zeros(len(cam))
    surface[seen] = view.depth[row[seen], u[seen]]
    behind = np.full(len(cam), np.nan)
    returned = seen & (surface > 0)
    behind[returned] = z[returned] - surface[returned]
    return behind
