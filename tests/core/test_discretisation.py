from __future__ import annotations

import numpy as np
import pytest

from graspd.core.discretisation import (
    DEPTHS,
    NUM_ANGLES,
    NUM_VIEWS,
    bin_rotations,
    fibonacci_views,
    inplane_angles,
    rotation_from_approach,
)
from graspd.core.gripper import GRASPNET_GRIPPER, PANDA_GRIPPER, GripperSpec


def test_fibonacci_views_follow_graspnet_formula() -> None:
    v = fibonacci_views()
    assert v.shape == (NUM_VIEWS, 3)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1, atol=1e-6)
    i = np.arange(NUM_VIEWS)
    np.testing.assert_allclose(v[:, 2], (2 * i + 1) / NUM_VIEWS - 1, atol=1e-6)
    phi = (np.sqrt(5) - 1) / 2
    np.testing.assert_allclose(np.arctan2(v[:, 1], v[:, 0]),
                               np.angle(np.exp(1j * 2 * np.pi * i * phi)), atol=1e-5)
    # Evenly spread: the closest pair is not much closer than the mean spacing.
    d = np.linalg.norm(v[:, None] - v[None], axis=-1) + np.eye(NUM_VIEWS) * 9
    assert d.min() > 0.5 * np.sqrt(4 * np.pi / NUM_VIEWS)


def test_angles_and_depths() -> None:
    np.testing.assert_allclose(inplane_angles(), np.arange(NUM_ANGLES) * np.pi / NUM_ANGLES, atol=1e-7)
    assert DEPTHS == (0.01, 0.02, 0.03, 0.04)


def test_rotation_is_proper_with_approach_first() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(100, 3))
    ang = rng.uniform(0, np.pi, 100)
    R = rotation_from_approach(a, ang)
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.tile(np.eye(3), (100, 1, 1)), atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(R), 1, atol=1e-5)
    np.testing.assert_allclose(R[:, :, 0], a / np.linalg.norm(a, axis=1, keepdims=True), atol=1e-6)


def test_rotation_matches_graspnetapi_construction() -> None:
    """graspnetAPI: R = [x | y0 | x cross y0] @ Rx(angle), y0 = (-a_y, a_x, 0) normalised."""
    a = np.array([0.3, -0.5, 0.8])
    angle = 0.7
    x = a / np.linalg.norm(a)
    y0 = np.array([-x[1], x[0], 0.0]) / np.linalg.norm([-x[1], x[0]])
    R2 = np.stack([x, y0, np.cross(x, y0)], axis=-1)
    c, s = np.cos(angle), np.sin(angle)
    R1 = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    np.testing.assert_allclose(rotation_from_approach(a, angle), R2 @ R1, atol=1e-6)


def test_rotation_along_z_uses_y_axis() -> None:
    R = rotation_from_approach(np.array([0.0, 0.0, -1.0]), 0.0)
    np.testing.assert_allclose(R[:, 1], [0, 1, 0], atol=1e-7)


def test_bin_rotations_approach_is_minus_view() -> None:
    R = bin_rotations()
    assert R.shape == (NUM_VIEWS, NUM_ANGLES, 3, 3)
    np.testing.assert_allclose(R[:, 3, :, 0], -fibonacci_views(), atol=1e-6)


def test_gripper_profiles() -> None:
    assert GRASPNET_GRIPPER.max_width == 0.10 and GRASPNET_GRIPPER.height == 0.02
    assert PANDA_GRIPPER.max_width == 0.08
    assert GripperSpec.from_dict(PANDA_GRIPPER.to_dict()) == PANDA_GRIPPER
    with pytest.raises(ValueError, match="max_width"):
        GripperSpec(max_width=-1.0)
