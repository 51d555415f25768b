"""GSNet's discrete grasp space: approach views x in-plane angles x depths, defined once.

A grasp bin (view i, angle j, depth k) means: approach = -VIEWS[i] (the view vector points
from the grasp point towards the gripper), rotation = rotation_from_approach(-VIEWS[i],
ANGLES[j]), depth = DEPTHS[k]. Labels (P, NUM_VIEWS, NUM_ANGLES, NUM_DEPTHS) use this order.
"""

from __future__ import annotations

import numpy as np

NUM_VIEWS = 300  # GSNet / graspnetAPI approach views
NUM_ANGLES = 12  # in-plane rotations k * pi / 12
DEPTHS = (0.01, 0.02, 0.03, 0.04)  # metres past the grasp point, GSNet
NUM_POINTS = 20000  # GSNet's input: the points it samples from the workspace's cloud
NUM_DEPTHS = len(DEPTHS)
GOLDEN_PHI = (np.sqrt(5.0) - 1.0) / 2.0  # graspnetAPI generate_views


def fibonacci_views(n: int = NUM_VIEWS) -> np.ndarray:
    """Unit view vectors on a Fibonacci sphere, graspnetAPI's generate_views.

    Returns: (n, 3) float32; z_i = (2i+1)/n - 1, azimuth 2*pi*i*phi.
    """
    i = np.arange(n, dtype=np.float64)
    z = (2.0 * i + 1.0) / n - 1.0
    r = np.sqrt(1.0 - z**2)
    azimuth = 2.0 * np.pi * i * GOLDEN_PHI
    return np.stack([r * np.cos(azimuth), r * np.sin(azimuth), z], axis=-1).astype(np.float32)


def inplane_angles(n: int = NUM_ANGLES) -> np.ndarray:
    """(n,) float32 angles k * pi / n in [0, pi): the closing axis is symmetric under pi."""
    return (np.arange(n, dtype=np.float64) * np.pi / n).astype(np.float32)


def rotation_from_approach(approach: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
    """Grasp rotations from approach vectors and in-plane angles (graspnetAPI convention).

    approach: (..., 3) approach directions (need not be unit); angle: (...) or scalar, radians.
    Returns: (..., 3, 3) float32 with columns [approach, closing, approach x closing].
    The closing axis before the in-plane turn is (-a_y, a_x, 0), or +y when approach is +-z.
    """
    a = np.asarray(approach, dtype=np.float64)
    ang = np.broadcast_to(np.asarray(angle, dtype=np.float64), a.shape[:-1])
    x = a / np.linalg.norm(a, axis=-1, keepdims=True)
    y = np.stack([-x[..., 1], x[..., 0], np.zeros_like(x[..., 0])], axis=-1)
    y_norm = np.linalg.norm(y, axis=-1, keepdims=True)
    degenerate = y_norm[..., 0] < 1e-9
    y = np.where(degenerate[..., None], np.array([0.0, 1.0, 0.0]), y / np.maximum(y_norm, 1e-12))
    z = np.cross(x, y)
    c, s = np.cos(ang)[..., None], np.sin(ang)[..., None]
    # Rotating the (y, z) pair about x by the in-plane angle.
    y_rot = c * y + s * z
    z_rot = -s * y + c * z
    return np.stack([x, y_rot, z_rot], axis=-1).astype(np.float32)


def bin_rotations(views: np.ndarray | None = None, angles: np.ndarray | None = None) -> np.ndarray:
    """Rotation of every (view, angle) bin: (V, A, 3, 3) float32, approach = -view."""
    views = fibonacci_views() if views is None else views
    angles = inplane_angles() if angles is None else angles
    approach = np.broadcast_to(-views[:, None, :], (len(views), len(angles), 3))
    return rotation_from_approach(approach, np.broadcast_to(angles[None, :], approach.shape[:2]))
