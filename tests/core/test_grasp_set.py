from __future__ import annotations

import io

import numpy as np
import pytest

from graspd.core.discretisation import rotation_from_approach
from graspd.core.grasp_set import (
    GRASP_ARRAY_LEN,
    GraspSet,
    quaternion_xyzw_to_rotation,
    rotation_to_quaternion_xyzw,
)


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return quaternion_xyzw_to_rotation(q)


def random_grasps(rng: np.random.Generator, n: int, spread: float = 0.2) -> GraspSet:
    return GraspSet.from_components(
        translations=rng.uniform(-spread, spread, size=(n, 3)),
        rotations=random_rotations(rng, n),
        widths=rng.uniform(0.01, 0.1, n), depths=rng.choice([0.01, 0.02, 0.03, 0.04], n),
        scores=rng.uniform(0, 1, n), object_ids=rng.integers(-1, 5, n))


def reference_nms(g: GraspSet, t_thresh: float, r_thresh: float) -> np.ndarray:
    """graspnetAPI's greedy loop, one grasp at a time."""
    order = np.argsort(-g.scores, kind="stable")
    removed = np.zeros(len(g), dtype=bool)
    keep = []
    for pos, i in enumerate(order):
        if removed[pos]:
            continue
        keep.append(i)
        for later in range(pos + 1, len(order)):
            j = order[later]
            t = np.linalg.norm(g.translations[i] - g.translations[j])
            cos = (np.trace(g.rotations[i] @ g.rotations[j].T) - 1) / 2
            r = np.arccos(np.clip(cos, -1, 1))
            if t < t_thresh and r < r_thresh:
                removed[later] = True
    return np.array(keep)


def test_layout_matches_graspnetapi_columns() -> None:
    rng = np.random.default_rng(0)
    g = random_grasps(rng, 5)
    a = g.array
    assert a.shape == (5, GRASP_ARRAY_LEN) and a.dtype == np.float32
    np.testing.assert_array_equal(a[:, 0], g.scores)
    np.testing.assert_array_equal(a[:, 1], g.widths)
    np.testing.assert_array_equal(a[:, 4:13].reshape(-1, 3, 3), g.rotations)
    np.testing.assert_array_equal(a[:, 13:16], g.translations)
    np.testing.assert_array_equal(a[:, 16].astype(int), g.object_ids)


def test_npy_is_plain_np_save_of_the_array(tmp_path) -> None:
    g = random_grasps(np.random.default_rng(1), 7)
    path = tmp_path / "g.npy"
    g.save_npy(path)
    expected = io.BytesIO()
    np.save(expected, g.array)
    assert path.read_bytes() == expected.getvalue()
    np.testing.assert_array_equal(GraspSet.from_npy(path).array, g.array)


def test_reads_a_float64_graspgroup_file(tmp_path) -> None:
    """graspnetAPI's GraspGroup holds float64; its files must load."""
    g = random_grasps(np.random.default_rng(2), 3)
    np.save(tmp_path / "gg.npy", g.array.astype(np.float64))
    np.testing.assert_allclose(GraspSet.from_npy(tmp_path / "gg.npy").array, g.array)


def test_rejects_wrong_shape() -> None:
    with pytest.raises(ValueError, match=r"\(N, 17\)"):
        GraspSet(np.zeros((3, 16)))


def test_quaternion_round_trip_and_order() -> None:
    rng = np.random.default_rng(3)
    rot = random_rotations(rng, 500)
    q = rotation_to_quaternion_xyzw(rot)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1, atol=1e-6)
    assert (q[:, 3] >= 0).all()
    np.testing.assert_allclose(quaternion_xyzw_to_rotation(q), rot, atol=1e-5)
    # 90 degrees about z is (0, 0, sin 45, cos 45) in (x, y, z, w) order.
    rz = np.array([[[0, -1, 0], [1, 0, 0], [0, 0, 1]]], dtype=np.float32)
    np.testing.assert_allclose(rotation_to_quaternion_xyzw(rz)[0], [0, 0, np.sqrt(0.5), np.sqrt(0.5)],
                               atol=1e-6)


def test_poses_axes_and_transform() -> None:
    rng = np.random.default_rng(4)
    g = random_grasps(rng, 20)
    poses = g.poses
    np.testing.assert_allclose(poses[:, :3, 3], g.translations)
    np.testing.assert_allclose(g.approaches, g.rotations[:, :, 0])
    np.testing.assert_allclose(g.closing_axes, g.rotations[:, :, 1])
    T = np.eye(4)
    T[:3, :3] = random_rotations(rng, 1)[0]
    T[:3, 3] = [0.1, -0.2, 0.3]
    moved = g.transformed(T)
    np.testing.assert_allclose(moved.poses, T.astype(np.float32) @ poses, atol=1e-5)
    np.testing.assert_array_equal(moved.widths, g.widths)
    np.testing.assert_array_equal(g.poses, poses)  # input unchanged


def test_sort_top_k_and_indexing() -> None:
    g = random_grasps(np.random.default_rng(5), 50)
    s = g.sorted_by_score()
    assert (np.diff(s.scores) <= 0).all()
    top = g.top_k(5)
    np.testing.assert_array_equal(top.scores, np.sort(g.scores)[::-1][:5])
    assert len(g[3]) == 1 and len(g[g.scores > 0.5]) == int((g.scores > 0.5).sum())
    assert len(GraspSet.concatenate([g, top])) == 55


@pytest.mark.parametrize("n, spread", [(300, 0.05), (400, 0.3)])
def test_nms_matches_greedy_reference(n: int, spread: float) -> None:
    rng = np.random.default_rng(n)
    g = random_grasps(rng, n, spread)
    # Many near-duplicate rotations so the rotation threshold matters too.
    base = random_rotations(rng, 4)
    small = rotation_from_approach(rng.normal(size=(n, 3)) * 0.3 + [1, 0, 0], rng.uniform(0, 0.6, n))
    rot = np.einsum("nij,njk->nik", base[rng.integers(0, 4, n)], small)
    g = GraspSet.from_components(g.translations, rot, g.widths, g.depths, g.scores)
    kept = g.nms()
    ref = reference_nms(g, 0.03, np.deg2rad(30))
    np.testing.assert_array_equal(kept.array, g[ref].array)
    assert 0 < len(kept) < n


@pytest.mark.parametrize("n", [300, 1500])
def test_nms_with_accept_is_the_nms_of_the_accepted_and_asks_less(n: int) -> None:
    rng = np.random.default_rng(7 + n)
    g = random_grasps(rng, n, 0.05)
    rejected = rng.random(n) < 0.3  # a stand-in predicate (the detector's is its collision check)
    asked: list[int] = []

    def accept(rows: np.ndarray) -> np.ndarray:
        assert len(np.unique(rows)) == len(rows)
        asked.extend(rows.tolist())
        return ~rejected[rows]

    kept = g.nms(accept=accept)
    np.testing.assert_array_equal(kept.array, g[~rejected].nms().array)
    assert len(set(asked)) == len(asked)  # each grasp asked about at most once
    if n > 256:  # past the first block, grasps a kept one suppresses are never asked about
        assert len(asked) < n


def test_nms_thresholds_are_strict_and_both_needed() -> None:
    rot = np.tile(np.eye(3, dtype=np.float32), (4, 1, 1))
    turned = rotation_from_approach(np.array([1.0, 0, 0]), np.deg2rad(40))
    rot[3] = turned
    t = np.array([[0, 0, 0], [0.02, 0, 0], [0.031, 0, 0], [0.0, 0.001, 0]])
    g = GraspSet.from_components(t, rot, 0.05, 0.02, scores=[0.9, 0.8, 0.7, 0.6])
    kept = g.nms()
    # 1: close and same rotation -> removed; 2: 3.1 cm away -> kept; 3: rotated 40 deg -> kept.
    np.testing.assert_allclose(kept.scores, [0.9, 0.7, 0.6])
