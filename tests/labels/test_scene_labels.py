"""Scene labels: table and neighbour collisions of label grasps, point and frame graspness."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from graspd.core.discretisation import DEPTHS, bin_rotations
from graspd.core.gripper import GRASPNET_GRIPPER
from graspd.labels.annotation import AnnotationConfig, annotate_object
from graspd.labels.object_mesh import ObjectMesh
from graspd.labels.scene_labels import point_graspness, scene_collision_masks
from graspd.labels.swept_collision import corridor_start, half_space_collisions


def box(size, name="box") -> ObjectMesh:
    m = o3d.geometry.TriangleMesh.create_box(*size)
    m.translate(-np.asarray(size) / 2)
    return ObjectMesh.from_legacy(name, m)


def test_half_space_is_the_lowest_point_of_the_swept_gripper() -> None:
    rng = np.random.default_rng(0)
    g = GRASPNET_GRIPPER
    normal = rng.normal(size=3)
    normal /= np.linalg.norm(normal)
    centre, radius = np.zeros(3), 0.05
    points = rng.uniform(-0.03, 0.03, (3, 3))
    widths = rng.uniform(0.02, 0.1, (3, 300, 12, 4)).astype(np.float32)
    offset = -0.04
    got = half_space_collisions(normal, offset, centre, radius, g, points, widths)
    rotations = bin_rotations().astype(np.float64)
    # Brute force: dense samples of the two swept fingers and the swept palm.
    for _ in range(400):
        p, v, a, k = rng.integers(3), rng.integers(300), rng.integers(12), rng.integers(4)
        R, w, d = rotations[v, a], widths[p, v, a, k], DEPTHS[k]
        x_start = corridor_start(radius, g) - (points[p] - centre) @ R[:, 0]
        xs = np.linspace(x_start, d, 40)
        ys = np.concatenate([np.linspace(-w / 2 - g.finger_width, -w / 2, 5),
                             np.linspace(w / 2, w / 2 + g.finger_width, 5)])
        zs = np.linspace(-g.height / 2, g.height / 2, 5)
        fingers = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), -1).reshape(-1, 3)
        palm_x = np.linspace(x_start, -g.depth_base, 20)
        palm_y = np.linspace(-w / 2 - g.finger_width, w / 2 + g.finger_width, 20)
        palm = np.stack(np.meshgrid(palm_x, palm_y, zs, indexing="ij"), -1).reshape(-1, 3)
        lowest = ((np.concatenate([fingers, palm]) @ R.T + points[p]) @ normal).min()
        assert got[p, v, a, k] == (lowest < offset - 1e-9) or abs(lowest - offset) < 1e-6


def nearest_bin(approach: np.ndarray, closing: np.ndarray) -> tuple[int, int]:
    R = bin_rotations()
    score = R[..., 0] @ approach + np.abs(R[..., 1] @ closing) * 0.5
    v, a = np.unravel_index(np.argmax(score), score.shape)
    return int(v), int(a)


def test_neighbour_and_table_collisions_of_a_top_grasp() -> None:
    # Box A (4 x 6 x 10 cm) stands on the table; the label point is the centre of its top face.
    a = box((0.04, 0.06, 0.10), "a")
    ann = annotate_object(a, AnnotationConfig(num_points=1), points=np.array([[0.0, 0.0, 0.05]]))
    T_a = np.eye(4)
    T_a[2, 3] = 0.05
    top_down_x = nearest_bin(np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0]))
    top_down_y = nearest_bin(np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0]))
    valid = ann.valid(1.0)[0]
    assert valid[top_down_x].all() and valid[top_down_y].all()
    # Alone on the table: the top grasps stay free; grasps from below the table do not.
    alone = scene_collision_masks({1: ann}, {1: a}, {1: T_a})[1][0]
    assert not alone[top_down_x].any() and not alone[top_down_y].any()
    from_below = nearest_bin(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
    assert alone[from_below].all()
    # Box B beside A along +y, 2 mm clear of A's 6 cm side: closing along y puts a finger in B.
    b = box((0.04, 0.04, 0.10), "b")
    T_b = np.eye(4)
    T_b[:3, 3] = [0.0, 0.03 + 0.002 + 0.02, 0.05]
    masks = scene_collision_masks({1: ann}, {1: a, 2: b}, {1: T_a, 2: T_b})[1][0]
    assert masks[top_down_y].all()
    assert not masks[top_down_x].any()  # fingers at x = +-2.5..3.5 cm stay clear of B
    # Graspness counts only valid, scene-free grasps.
    assert point_graspness(ann, masks)[0] < point_graspness(ann, alone)[0] <= ann.valid(0.8).mean() + 1e-9
