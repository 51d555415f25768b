"""An interactive 3D view of a cloud and its grasps (open3d's viewer), as graspnet-baseline's
demo shows them: the cloud coloured as the PNG renderer colours it, each grasp's gripper
outline coloured by rank. open3d is optional for the client: only this needs it."""

from __future__ import annotations

import os
import sys

import numpy as np

from graspd.client.render import gripper_segments, height_colours, rank_colours, support_plane
from graspd.core.grasp_set import GraspSet
from graspd.core.gripper import GRASPNET_GRIPPER, GripperSpec


def scene_geometries(points: np.ndarray, grasps: GraspSet,
                     gripper: GripperSpec = GRASPNET_GRIPPER) -> list:
    """[the coloured point cloud, one LineSet of every gripper outline]: open3d geometries."""
    import open3d as o3d

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.colors = o3d.utility.Vector3dVector(height_colours(points, support_plane(points)) / 255.0)
    segments = gripper_segments(grasps, gripper).astype(np.float64)  # (N, S, 2, 3)
    ends = np.arange(2 * segments.shape[0] * segments.shape[1]).reshape(-1, 2)
    lines = o3d.geometry.LineSet(o3d.utility.Vector3dVector(segments.reshape(-1, 3)),
                                 o3d.utility.Vector2iVector(ends))
    per_line = np.repeat(rank_colours(len(grasps)), segments.shape[1], axis=0) / 255.0
    lines.colors = o3d.utility.Vector3dVector(per_line.reshape(-1, 3))
    return [cloud, lines]


def show_grasps(points: np.ndarray, grasps: GraspSet, title: str = "graspd",
                gripper: GripperSpec = GRASPNET_GRIPPER) -> None:
    """Open the viewer; returns when its window is closed. Raises RuntimeError when open3d is
    missing or there is no display to open a window on."""
    try:
        import open3d as o3d
    except ImportError:
        raise RuntimeError("showing grasps needs open3d (pip install open3d)") from None
    headless = not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if sys.platform.startswith("linux") and headless:
        raise RuntimeError("no display to show grasps on (DISPLAY is not set): use --render OUT.png")
    o3d.visualization.draw_geometries(scene_geometries(points, grasps, gripper), window_name=title)
