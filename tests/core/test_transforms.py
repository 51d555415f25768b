"""Rigid transforms: inverse and look-at geometry, and bit-for-bit the inline arithmetic they replace."""

from __future__ import annotations

import numpy as np
import pytest

from graspd.core.transforms import invert_rigid, look_at_poses, transform_points


def random_rigid(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 4, 4) float64 rigid transforms: rotations from QR of Gaussians, translations up to 1 m."""
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1.0
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = q
    T[:, :3, 3] = rng.uniform(-1.0, 1.0, size=(n, 3))
    return T


def test_invert_then_apply_is_the_identity() -> None:
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.5, 0.5, size=(200, 3))
    for T in random_rigid(rng, 20):
        inv = invert_rigid(T)
        np.testing.assert_allclose(inv @ T, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(transform_points(inv, transform_points(T, points)), points, atol=1e-12)
        np.testing.assert_allclose(inv, np.linalg.inv(T), atol=1e-12)
        assert np.array_equal(inv[:3, :3], T[:3, :3].T)  # the rotation is transposed, not computed


@pytest.mark.parametrize("points_dtype", [np.float32, np.float64])
def test_transform_points_is_the_inline_expression_bit_for_bit(points_dtype) -> None:
    """The form the call sites wrote (``points @ T[:3, :3].T + T[:3, 3]``), also on a pose
    that is a view into a stack and on float32 points (promoted to float64 by T): any other
    order of the same operations, ``(R @ points.T).T + t`` say, may round differently."""
    rng = np.random.default_rng(1)
    poses = random_rigid(rng, 8)
    for n in (1, 7, 1000):
        points = rng.uniform(-0.3, 0.3, size=(n, 3)).astype(points_dtype)
        for i in range(len(poses)):
            T = poses[i]
            inline = points @ T[:3, :3].T + T[:3, 3]
            out = transform_points(T, points)
            assert out.dtype == inline.dtype == np.float64 and np.array_equal(out, inline)
            assert np.array_equal(transform_points(T, points.astype(np.float64)),
                                  points.astype(np.float64) @ T[:3, :3].T + T[:3, 3])


def test_invert_rigid_is_the_former_inline_inverse_bit_for_bit() -> None:
    rng = np.random.default_rng(2)
    for T in random_rigid(rng, 20):
        inline = np.eye(4)
        inline[:3, :3] = T[:3, :3].T
        inline[:3, 3] = -T[:3, :3].T @ T[:3, 3]
        assert np.array_equal(invert_rigid(T), inline)


def test_look_at_is_a_proper_rotation_facing_the_target_with_a_level_horizon() -> None:
    rng = np.random.default_rng(3)
    eyes = rng.uniform(-1.0, 1.0, size=(50, 3)) + [0.0, 0.0, 1.5]
    targets = rng.uniform(-0.1, 0.1, size=(50, 3))
    poses = look_at_poses(eyes, targets)
    assert poses.shape == (50, 4, 4) and poses.dtype == np.float64
    R = poses[:, :3, :3]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    to_target = (targets - eyes) / np.linalg.norm(targets - eyes, axis=1, keepdims=True)
    np.testing.assert_allclose(R[:, :, 2], to_target, atol=1e-12)  # camera z (forward) at the target
    np.testing.assert_allclose(R[:, 2, 0], 0.0, atol=1e-12)  # image x stays horizontal
    assert (R[:, 2, 1] < 0).all()  # image y (down) points down the world's vertical
    np.testing.assert_array_equal(poses[:, :3, 3], eyes)
    np.testing.assert_array_equal(poses[:, 3], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (50, 4)))
    # The target maps onto the optical axis, in front of the camera.
    in_camera = np.stack([transform_points(invert_rigid(T), t[None])[0]
                          for T, t in zip(poses, targets, strict=True)])
    np.testing.assert_allclose(in_camera[:, :2], 0.0, atol=1e-12)
    assert (in_camera[:, 2] > 0).all()


def test_look_at_straight_down_keeps_x_along_world_x() -> None:
    (T,) = look_at_poses(np.array([0.2, 0.1, 0.8]), np.array([0.2, 0.1, 0.0]))
    np.testing.assert_allclose(T[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-12)
