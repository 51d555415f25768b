from __future__ import annotations

import numpy as np
import pytest
import torch

from graspd.core.discretisation import bin_rotations
from graspd.core.grasp_set import GraspSet
from graspd.models.collision_detector import (
    COLLISION_THRESH,
    GSNET_COLLISION_THRESH,
    CollisionConfig,
    ModelFreeCollisionDetector,
    detect_collisions,
    voxel_downsample,
)


def solid_box(center, size: float, step: float = 0.005) -> np.ndarray:
    axis = np.arange(-size / 2, size / 2 + 1e-9, step)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    return (grid + np.asarray(center)).astype(np.float32)


def grasp(translation, width: float, depth: float = 0.02, rotation=None) -> GraspSet:
    R = np.eye(3) if rotation is None else rotation
    return GraspSet.from_components(np.asarray(translation)[None], np.asarray(R)[None], width, depth)


def test_grasp_around_a_small_box_is_free_and_not_empty() -> None:
    box = solid_box((0, 0, 0), 0.04)
    result = detect_collisions(grasp((0, 0, 0), width=0.08), box)
    assert not result.collision[0] and not result.empty[0]


def test_a_finger_inside_the_box_collides() -> None:
    box = solid_box((0, 0, 0), 0.04)
    result = detect_collisions(grasp((0, 0, 0), width=0.02), box)
    assert result.collision[0] and result.iou[0] > 0.01
    # The palm sweeping through the box on the way in also collides.
    assert detect_collisions(grasp((0.07, 0, 0), width=0.08), box).collision[0]


def test_one_occupied_voxel_collides_at_the_default_threshold_not_at_gsnets() -> None:
    one_point = np.array([[0.0, -0.045, 0.0]], np.float32)  # inside the left finger (y < -w/2)
    g = grasp((0, 0, 0), width=0.08)
    default = detect_collisions(g, one_point)
    assert COLLISION_THRESH == 0.0 and default.collision[0] and 0 < default.iou[0] < GSNET_COLLISION_THRESH
    gsnet = detect_collisions(g, one_point, CollisionConfig(collision_thresh=GSNET_COLLISION_THRESH))
    assert not gsnet.collision[0]


def test_a_grasp_in_empty_space_is_empty_and_free() -> None:
    box = solid_box((0, 0, 0), 0.04)
    far = GraspSet.concatenate([grasp((0.5, 0.5, 0.5), 0.08), grasp((0.5, 0.5, 0.5), 0.0)])
    result = detect_collisions(far, box)
    assert result.empty.tolist() == [True, True] and result.collision.tolist() == [False, False]
    nothing = detect_collisions(grasp((0, 0, 0), 0.05), np.zeros((0, 3), np.float32))
    assert nothing.empty[0] and not nothing.collision[0]


def naive_detect(points: np.ndarray, grasps: GraspSet, config: CollisionConfig):
    """Reference: GSNet's per-part masks, one grasp at a time, float64."""
    g = config.gripper
    L, fw, v3 = g.finger_length, g.finger_width, config.voxel_size**3
    a = max(g.approach_distance, g.finger_width)
    iou, inner = [], []
    for row in grasps.array.astype(np.float64):
        w, h, d, R, t = row[1], row[2], row[3], row[4:13].reshape(3, 3), row[13:16]
        x, y, z = ((points - t) @ R).T
        height = (z > -h / 2) & (z < h / 2)
        fingers_x = (x > d - L) & (x < d)
        left = height & fingers_x & (y > -(w / 2 + fw)) & (y < -w / 2)
        right = height & fingers_x & (y < w / 2 + fw) & (y > w / 2)
        across = (y > -(w / 2 + fw)) & (y < w / 2 + fw)
        bottom = height & across & (x <= d - L) & (x > d - L - fw)
        shifting = height & across & (x <= d - L - fw) & (x > d - L - fw - a)
        volume = (2 * h * L * fw + h * (w + 2 * fw) * fw + h * (w + 2 * fw) * a) / v3
        iou.append((left | right | bottom | shifting).sum() / volume)
        inner.append((height & fingers_x & (y >= -w / 2) & (y <= w / 2)).sum() / max(h * L * w / v3, 1e-6))
    return np.array(iou) > config.collision_thresh, np.array(inner) < config.empty_thresh, np.array(iou)


def random_scene_and_grasps(k: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    table = np.c_[rng.uniform(-0.3, 0.3, (1500, 2)), np.zeros(1500)]
    blobs = rng.normal(0, 0.02, (2000, 3)) + np.repeat(rng.uniform(-0.25, 0.25, (5, 3)), 400, 0)
    scene = np.concatenate([table, blobs]).astype(np.float32)
    rotations = bin_rotations().reshape(-1, 3, 3)[rng.integers(0, 3600, k)]
    centres = scene[rng.integers(0, len(scene), k)] + rng.normal(0, 0.03, (k, 3))
    widths, depths = rng.uniform(0, 0.1, k), rng.choice([0.01, 0.02, 0.03, 0.04], k)
    grasps = GraspSet.from_components(centres, rotations, widths, depths, heights=rng.uniform(0.01, 0.03, k))
    return scene, grasps


def test_vectorised_detector_matches_the_per_grasp_reference() -> None:
    scene, grasps = random_scene_and_grasps(300)
    detector = ModelFreeCollisionDetector(scene)
    result = detector.detect(grasps)
    collision, empty, iou = naive_detect(detector.points.double().numpy(), grasps, detector.config)
    np.testing.assert_allclose(result.iou, iou, rtol=1e-5, atol=1e-6)
    assert np.array_equal(result.collision, collision) and np.array_equal(result.empty, empty)
    assert 0.2 < collision.mean() < 0.9 and 0.1 < empty.mean() < 0.9  # the scene exercises both outcomes
    assert (~collision & ~empty).sum() > 10


def test_chunking_gives_identical_results() -> None:
    scene, grasps = random_scene_and_grasps(200, seed=1)
    voxels = len(ModelFreeCollisionDetector(scene).points)
    small = ModelFreeCollisionDetector(scene, CollisionConfig(chunk_pairs=7 * voxels)).detect(grasps)
    whole = ModelFreeCollisionDetector(torch.from_numpy(scene), CollisionConfig(chunk_pairs=1 << 30))
    whole = whole.detect(grasps)
    for a, b in zip(small, whole, strict=True):
        assert np.array_equal(a, b)
    assert ModelFreeCollisionDetector(scene).detect(GraspSet()).collision.shape == (0,)


def test_voxel_downsample_averages_each_voxel() -> None:
    pts = torch.tensor([[0.001, 0.001, 0.001], [0.009, 0.009, 0.009], [0.015, 0.0, 0.0]])
    out = voxel_downsample(pts, 0.01)
    assert out.shape == (2, 3)
    torch.testing.assert_close(out, torch.tensor([[0.005, 0.005, 0.005], [0.015, 0.0, 0.0]]))


@pytest.mark.parametrize("spread", [0.3, 30.0])  # a table-top grid (counted per cell), a sparse one (unique)
def test_voxel_downsample_is_the_mean_per_voxel_in_key_order(spread) -> None:
    gen = torch.Generator().manual_seed(0)
    pts = torch.rand(5000, 3, generator=gen) * spread
    pts[2500:] = pts[:2500] + 0.001  # shared voxels
    cells = torch.floor(pts / 0.01).to(torch.int64)
    _, inverse, counts = torch.unique(cells, dim=0, return_inverse=True, return_counts=True)
    expected = torch.zeros(len(counts), 3).index_add_(0, inverse, pts) / counts[:, None]
    assert torch.equal(voxel_downsample(pts, 0.01), expected)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="voxel_size"):
        CollisionConfig(voxel_size=0.0)
    with pytest.raises(ValueError, match="chunk_pairs"):
        CollisionConfig(chunk_pairs=0)


def test_grasps_spread_over_a_wide_scene_cost_about_chunk_pairs() -> None:
    # A 64 x 48 m plane (a depth image with fx = 1): every grasp once met every voxel, 10 s a frame.
    rng = np.random.default_rng(0)
    scene = np.c_[rng.uniform((-32, -24), (32, 24), (60_000, 2)), np.ones(60_000)].astype(np.float32)
    rotations = bin_rotations().reshape(-1, 3, 3)[rng.integers(0, 3600, 200)]
    grasps = GraspSet.from_components(scene[rng.integers(0, len(scene), 200)], rotations, 0.05, 0.02)
    detector = ModelFreeCollisionDetector(scene, CollisionConfig(chunk_pairs=1 << 20))
    pairs: list[int] = []
    chunk = detector._chunk

    def counted(rows, centre, reach, points, sq_norms):
        pairs.append(len(rows) * len(points))
        return chunk(rows, centre, reach, points, sq_norms)

    detector._chunk = counted
    result = detector.detect(grasps)
    assert len(grasps) * len(detector.points) > 10 * detector.config.chunk_pairs  # 12 M pairs in all
    assert sum(pairs) < 2 * detector.config.chunk_pairs
    one_pass = ModelFreeCollisionDetector(scene, CollisionConfig(chunk_pairs=1 << 40)).detect(grasps)
    for a, b in zip(result, one_pass, strict=True):
        assert np.array_equal(a, b)
