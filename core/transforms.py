"""Rigid transforms: 4x4 matrices T_a_b taking b-frame points into frame a.

Each function is the arithmetic its callers used to write inline, operation for operation
and in their dtypes, so datasets, labels and reports made before and after are bit-identical.
"""

from __future__ import annotations

import numpy as np


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) ``points`` mapped by the 4x4 rigid ``T``: ``points @ R.T + t``.

    No cast: float32 points with a float64 T come back float64 (numpy's promotion); a caller
    that wants float64 arithmetic on float32 points casts them first.
    """
    return points @ T[:3, :3].T + T[:3, 3]


def invert_rigid(T: np.ndarray) -> np.ndarray:
    """(4, 4) float64 inverse of a rigid T: (R.T, -R.T t), whose rotation is exactly R.T."""
    inv = np.eye(4)
    inv[:3, :3] = T[:3, :3].T
    inv[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return inv


def look_at_poses(eyes: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """OpenCV camera poses at ``eyes`` (N, 3) facing ``targets`` (N, 3), world z up.

    Returns: (N, 4, 4) float64 T_world_cam with columns right, down, forward (camera ->
    world; graspd.client.render.look_at returns the inverse, T_cam_world). A camera
    looking straight down gets x along world +x and y along world -y.
    """
    eyes, targets = np.atleast_2d(eyes).astype(np.float64), np.atleast_2d(targets).astype(np.float64)
    forward = targets - eyes
    forward /= np.linalg.norm(forward, axis=-1, keepdims=True)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    vertical = np.linalg.norm(right, axis=-1) < 1e-9
    right[vertical] = np.cross(forward[vertical], [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right, axis=-1, keepdims=True)
    down = np.cross(forward, right)
    T = np.tile(np.eye(4), (len(eyes), 1, 1))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = right, down, forward, eyes
    return T
