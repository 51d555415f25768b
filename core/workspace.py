"""Workspace boxes: the axis-aligned (2, 3) [min corner, max corner] boxes requests crop to.

One definition of "inside the box" for the server's request decoder, the detector and the
clients, so that all of them keep the same points.
"""

from __future__ import annotations

import numpy as np


def inside_box(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """(N,) bool: which of ``points`` (N, 3) lie in ``box`` (2, 3), bounds included, compared
    in the points' own dtype."""
    points = np.asarray(points)
    lo, hi = np.asarray(box, dtype=points.dtype)
    return ((points >= lo) & (points <= hi)).all(axis=1)


def camera_box_around(T_world_cam: np.ndarray, centre_world: np.ndarray, half_size: float) -> np.ndarray:
    """A camera-frame box (2, 3) of ``half_size`` metres around a world point (3,): the
    request's workspace (always camera frame) for a region the robot knows in the world."""
    T_cam_world = np.linalg.inv(np.asarray(T_world_cam, dtype=np.float64))
    centre = T_cam_world[:3, :3] @ np.asarray(centre_world, dtype=np.float64) + T_cam_world[:3, 3]
    return np.stack([centre - half_size, centre + half_size])
