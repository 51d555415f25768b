"""The least-squares plane fit that the renderer and the fallback segmenter share."""

from __future__ import annotations

import numpy as np

from graspd.core.plane import fit_plane


def test_fit_plane_recovers_a_tilted_noisy_plane() -> None:
    rng = np.random.default_rng(0)
    normal = np.array([0.2, -0.3, 0.93])
    normal /= np.linalg.norm(normal)
    u = np.cross(normal, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    a, b = rng.uniform(-0.3, 0.3, (2, 2000))  # wider along u: the first axis
    points = 0.5 * normal + 2 * a[:, None] * u + b[:, None] * v + rng.normal(0, 1e-4, (2000, 1)) * normal
    centre, axes = fit_plane(points)
    np.testing.assert_allclose(centre, points.mean(axis=0))
    np.testing.assert_allclose(axes @ axes.T, np.eye(3), atol=1e-12)  # orthonormal rows
    assert abs(abs(axes[2] @ normal) - 1) < 1e-6 and abs(abs(axes[0] @ u) - 1) < 1e-3
