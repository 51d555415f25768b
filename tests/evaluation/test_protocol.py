"""graspnetAPI's evaluation protocol on a hand-built frame whose every outcome is known analytically.

The scene, in the table frame (z up, table top z = 0), seen by a camera 0.6 m above looking down:
- box A, 0.04 x 0.06 x 0.08 m, centred at (-0.12, 0, 0.04), resting on the table;
- box B, 0.06 x 0.04 x 0.03 m, centred at (0, 0.12, 0.015);
- a sphere of radius 0.03 m centred at (0.12, 0, 0.03).
Grasps are written in the table frame and handed to the evaluator in the camera frame.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from graspd.core.discretisation import rotation_from_approach
from graspd.core.grasp_set import GraspSet
from graspd.evaluation.protocol import (
    SCALE_EVAL,
    EvalConfig,
    EvalFrame,
    EvalObject,
    FrameResult,
    assign_to_objects,
    collision_and_empty,
    evaluate_frame,
    make_table_points,
    model_points,
    precision_at_k,
    scale_filter,
    summarize,
)
from graspd.labels.force_closure import MU_EVAL
from graspd.labels.object_mesh import ObjectMesh

R_SPHERE = 0.03
BOX_A, BOX_B, SPHERE = 1, 2, 3  # instance ids
CENTRES = {BOX_A: (-0.12, 0.0, 0.04), BOX_B: (0.0, 0.12, 0.015), SPHERE: (0.12, 0.0, R_SPHERE)}
K = np.arange(1, 51, dtype=np.float64)  # k = 1..50
H50 = float((1.0 / K).sum())  # harmonic numbers: sum over k of 1/k
H2, H3 = 1.0 + 1 / 2, 1.0 + 1 / 2 + 1 / 3


def translation(t) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = t
    return T


# Camera 0.6 m above the table origin looking straight down: its x along the table's x,
# its z (optical axis) along -z, so its y is -y.
T_TABLE_CAM = np.array([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0.6], [0, 0, 0, 1]])
T_CAM_TABLE = np.linalg.inv(T_TABLE_CAM)


def box(size) -> ObjectMesh:
    m = o3d.geometry.TriangleMesh.create_box(*size)
    m.translate(-np.asarray(size) / 2)
    return ObjectMesh.from_legacy("box", m)


@pytest.fixture(scope="module")
def objects() -> list[EvalObject]:
    sphere = o3d.geometry.TriangleMesh.create_sphere(R_SPHERE, 120)
    meshes = {BOX_A: box((0.04, 0.06, 0.08)), BOX_B: box((0.06, 0.04, 0.03)),
              SPHERE: ObjectMesh.from_legacy("sphere", sphere)}
    return [EvalObject(i, mesh, T_CAM_TABLE @ translation(CENTRES[i]), model_points(mesh))
            for i, mesh in meshes.items()]


@pytest.fixture(scope="module")
def frame(objects: list[EvalObject]) -> EvalFrame:
    return EvalFrame(objects, T_CAM_TABLE)


def top_down(contact, phi: float, width: float, score: float, depth: float = 0.03) -> GraspSet:
    """Approach straight down, closing at angle phi from the table's x axis; ``contact`` is the
    centre of the contact line (translation + depth * approach), table frame."""
    R = rotation_from_approach(np.array([0.0, 0.0, -1.0]), np.pi / 2 - phi)  # closing (cos, sin, 0)
    t = np.asarray(contact, dtype=float) - depth * R[:, 0]
    return GraspSet.from_components(t[None], R[None], width, depth, score)


def side_on_box_b(score: float) -> GraspSet:
    """Approach along +x into box B's face x = -0.03, closing along y across its 0.04 m, the
    contact line 5 mm above the table: the fingers (+-0.01 m high) reach 5 mm below the top."""
    R = rotation_from_approach(np.array([1.0, 0.0, 0.0]), 0.0)  # closing +y, height +z
    contact = np.array([-0.01, 0.12, 0.005])
    t = contact - 0.02 * R[:, 0]
    return GraspSet.from_components(t[None], R[None], 0.06, 0.02, score)


def hand_made_grasps() -> GraspSet:
    """Six grasps, best first, in the camera frame; far enough apart in pose to survive NMS."""
    a = np.array(CENTRES[BOX_A])
    s = np.array(CENTRES[SPHERE])
    # Sphere, closing along y on a line offset along x by d: the normals tilt by asin(d / R),
    # so mu = tan(asin(d / R)) = 0.7 for d = R * 0.7 / sqrt(1 + 0.7^2); the next level is 0.8.
    offset = R_SPHERE * 0.7 / np.sqrt(1 + 0.7**2)
    grasps = [
        # g1 box A, across its 0.04 m (x) with 1 cm clearance each side, contact line 3 cm
        # below the top: antipodal faces, mu 0 -> the lowest level 0.2.
        top_down(a + [0, 0, 0.01], 0.0, 0.06, 0.9),
        # g2 box A, across its 0.06 m (y) with a 0.05 m opening: the fingers cut into the box.
        top_down(a + [0, 0, 0.01], np.pi / 2, 0.05, 0.8),
        # g3 10 cm above box A, closing on air: no points between the fingers -> empty.
        top_down(a + [0, 0, 0.16], 0.0, 0.06, 0.7),
        # g4 the sphere off centre: mu 0.7 -> level 0.8.
        top_down(s + [offset, 0, 0], np.pi / 2, 0.08, 0.6, depth=0.02),
        # g5 box B from the side, fingers through the table top -> collision.
        side_on_box_b(0.5),
        # g6 box A closing at 52 deg from x: the line meets the x faces (at y = 0.0256 < 0.03),
        # whose normals make 52 deg with it: tan 52 deg = 1.28 > 1.2 -> no force closure, mu 0.
        # 0.08 m clears the box, whose extent along that line is 0.02 cos + 0.03 sin = 0.0359.
        top_down(a + [0, 0, 0.01], np.deg2rad(52.0), 0.08, 0.4),
    ]
    return GraspSet.concatenate(grasps).transformed(T_CAM_TABLE)


def test_hand_made_frame_scores_and_precision(frame: EvalFrame) -> None:
    result = evaluate_frame(hand_made_grasps(), frame)
    np.testing.assert_array_equal(result.mu, np.float32([0.2, -1, -1, 0.8, -1, 0]))
    np.testing.assert_array_equal(result.object_ids, [BOX_A, BOX_A, BOX_A, SPHERE, BOX_B, BOX_A])
    np.testing.assert_array_equal(result.grasps.object_ids, result.object_ids)
    np.testing.assert_allclose(result.grasps.scores, [0.9, 0.8, 0.7, 0.6, 0.5, 0.4], rtol=1e-6)
    assert result.collision[[1, 4]].all() and not result.collision[[0, 2, 3, 5]].any()
    assert result.empty[2] and not result.empty[[0, 3, 5]].any()

    # Good at mu <= 0.2, 0.4, 0.6: g1 only (rank 1) -> 1/k for every k = 1..50.
    # Good at mu <= 0.8, 1.0, 1.2: g1 and g4 (rank 4) -> 1/k for k < 4, 2/k from k = 4.
    expected = np.empty((50, 6))
    expected[:, :3] = 1 / K[:, None]
    expected[:, 3:] = (np.where(K < 4, 1, 2) / K)[:, None]
    np.testing.assert_allclose(result.precision, expected, rtol=1e-12)
    # AP = 100 * (3 H50 + 3 (2 H50 - H3)) / (50 * 6) = 3 H50 - H3      (= 11.664 %)
    # AP0.4 = 100 * H50 / 50 = 2 H50                                     (=  8.998 %)
    # AP0.8 = 100 * (2 H50 - H3) / 50 = 4 H50 - 2 H3                     (= 14.330 %)
    summary = summarize([result])
    assert summary["AP"] == pytest.approx(3 * H50 - H3, rel=1e-12)
    assert result.ap == pytest.approx(summary["AP"], rel=1e-12)
    assert summary["AP0.4"] == pytest.approx(2 * H50, rel=1e-12)
    assert summary["AP0.8"] == pytest.approx(4 * H50 - 2 * H3, rel=1e-12)
    assert summary["precision"] == pytest.approx([2 * H50] * 3 + [4 * H50 - 2 * H3] * 3, rel=1e-12)
    assert summary["mu_levels"] == list(MU_EVAL) and summary["frames"] == 1
    # g2, g5 collide; g3 is empty; g6 is no force closure; g1, g4 pass.
    assert summary["outcomes"] == pytest.approx({"grasps": 6, "collision": 2 / 6, "empty": 1 / 6,
                                                 "no_force_closure": 1 / 6, "force_closure": 2 / 6})


def test_grasp_through_the_table_scores_minus_one(objects: list[EvalObject], frame: EvalFrame) -> None:
    grasp = side_on_box_b(1.0).transformed(T_CAM_TABLE)
    on_table = evaluate_frame(grasp, frame)
    assert on_table.mu.tolist() == [-1.0] and on_table.collision[0]
    assert not on_table.precision.any()
    # The same grasp without the table: antipodal on box B's y faces.
    no_table = evaluate_frame(grasp, EvalFrame(objects, None))
    assert no_table.mu.tolist() == [pytest.approx(0.2)]
    np.testing.assert_allclose(no_table.precision[:, 0], 1 / K)


def test_per_object_and_top_k_caps(frame: EvalFrame) -> None:
    grasps = hand_made_grasps()
    # Two per object: box A keeps g1, g2 (drops g3, g6) -> g1, g2, g4, g5 with mu 0.2, -1, 0.8, -1.
    capped = evaluate_frame(grasps, frame, EvalConfig(max_per_object=2))
    np.testing.assert_array_equal(capped.object_ids, [BOX_A, BOX_A, SPHERE, BOX_B])
    np.testing.assert_array_equal(capped.mu, np.float32([0.2, -1, 0.8, -1]))
    # Low levels 1/k; high levels 1/k for k < 3, then 2/k: AP = 3 H50 - H2.
    assert capped.ap == pytest.approx(3 * H50 - H2, rel=1e-12)
    # Top 3 of the scene: g1, g2, g3 -> precision 1, 1/2, 1/3 at every level.
    top3 = evaluate_frame(grasps, frame, EvalConfig(top_k=3))
    assert len(top3.grasps) == 3 and top3.precision.shape == (3, 6)
    np.testing.assert_allclose(top3.precision, np.repeat([[1.0], [1 / 2], [1 / 3]], 6, axis=1))
    assert top3.ap == pytest.approx(100 * H3 / 3, rel=1e-12)
    # Ma et al.'s setting: top 20, 5 per object.
    scale = evaluate_frame(grasps, frame, SCALE_EVAL)
    assert scale.precision.shape == (20, 6) and len(scale.grasps) == 6


def test_nms_and_width_clipping(frame: EvalFrame) -> None:
    # A copy of g1 1 cm away at a lower score is suppressed; a width of 0.3 is clipped to 0.1.
    g1 = top_down(np.array(CENTRES[BOX_A]) + [0, 0, 0.01], 0.0, 0.3, 0.9)
    twin = top_down(np.array(CENTRES[BOX_A]) + [0.01, 0, 0.01], 0.0, 0.06, 0.8)
    result = evaluate_frame(GraspSet.concatenate([twin, g1]).transformed(T_CAM_TABLE), frame)
    assert len(result.grasps) == 1
    assert result.grasps.widths[0] == pytest.approx(0.1)
    assert result.mu.tolist() == [pytest.approx(0.2)]


def test_zero_grasps_and_no_objects_score_zero(frame: EvalFrame) -> None:
    no_objects = EvalFrame([], None)
    for result in (evaluate_frame(GraspSet(), frame), evaluate_frame(hand_made_grasps(), no_objects)):
        assert len(result.grasps) == 0 and result.mu.shape == (0,) and result.object_ids.shape == (0,)
        np.testing.assert_array_equal(result.precision, np.zeros((50, 6)))
        assert summarize([result])["AP"] == 0.0


def test_summarize_averages_frames(frame: EvalFrame) -> None:
    full = evaluate_frame(hand_made_grasps(), frame)
    empty = evaluate_frame(GraspSet(), frame)
    summary = summarize([full, empty])
    assert summary["frames"] == 2
    assert summary["AP"] == pytest.approx((3 * H50 - H3) / 2, rel=1e-12)
    assert summary["frame_AP"] == [pytest.approx(full.ap), 0.0]
    assert np.mean(summary["frame_AP"]) == pytest.approx(summary["AP"])
    assert summary["AP0.8"] == pytest.approx((4 * H50 - 2 * H3) / 2, rel=1e-12)
    assert summary["outcomes"]["grasps"] == 3.0  # per frame: 6 and 0
    assert summary["outcomes"]["force_closure"] == pytest.approx(2 / 6)
    assert summarize([empty])["outcomes"] == {"grasps": 0.0, "collision": 0.0, "empty": 0.0,
                                              "no_force_closure": 0.0, "force_closure": 0.0}
    with pytest.raises(ValueError, match="at least one"):
        summarize([])
    with pytest.raises(ValueError, match="expects"):
        summarize([full], SCALE_EVAL)


def test_precision_divisor_stays_k() -> None:
    p = precision_at_k(np.float32([0.4, 0.0, -1.0]), MU_EVAL, 5)
    np.testing.assert_allclose(p[:, 0], 0.0)  # 0.4 is not <= 0.2
    np.testing.assert_allclose(p[:, 1], [1, 1 / 2, 1 / 3, 1 / 4, 1 / 5])


def test_scale_filter_bins_by_width() -> None:
    widths = np.float32([0.0, 0.039, 0.04, 0.0699, 0.07, 0.1])
    grasps = GraspSet.from_components(np.zeros((6, 3)), np.broadcast_to(np.eye(3), (6, 3, 3)), widths, 0.02)
    np.testing.assert_array_equal(scale_filter(grasps, "small").widths, widths[:2])
    np.testing.assert_array_equal(scale_filter(grasps, "medium").widths, widths[2:4])
    np.testing.assert_array_equal(scale_filter(grasps, "large").widths, widths[4:])
    with pytest.raises(ValueError, match="scale"):
        scale_filter(grasps, "huge")  # type: ignore[arg-type]


def test_collision_and_empty_boxes() -> None:
    """Identity grasp at the origin, width 0.04, depth 0.02: fingers y in +-(0.02, 0.03),
    x in (-0.02, 0.02), z in +-0.01; palm x in (-0.03, -0.02)."""
    g = GraspSet.from_components(np.zeros((1, 3)), np.eye(3)[None], 0.04, 0.02)

    def test(*points):
        collision, empty = collision_and_empty(g, np.array(points, dtype=float), empty_threshold=1)
        return bool(collision[0]), bool(empty[0])

    assert test([0.0, -0.025, 0.0]) == (True, True)  # left finger
    assert test([0.0, 0.025, 0.005]) == (True, True)  # right finger
    assert test([-0.025, 0.0, 0.0]) == (True, True)  # palm
    assert test([0.025, 0.025, 0.0]) == (False, True)  # past the fingertip
    assert test([0.0, 0.025, 0.011]) == (False, True)  # above the fingers
    assert test([0.01, 0.0, 0.0]) == (False, False)  # between the fingers
    counts = np.zeros((10, 3))
    assert not collision_and_empty(g, counts)[1][0]  # 10 points are enough (graspnetAPI)
    assert collision_and_empty(g, counts[:9])[1][0]


def test_assign_to_objects_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    clouds = [rng.normal(c, 0.02, size=(n, 3)) for c, n in (((0, 0, 0.5), 300), ((0.1, 0, 0.5), 200),
                                                               ((0, 0.1, 0.6), 100))]
    queries = rng.uniform(-0.05, 0.15, size=(257, 3)) + [0, 0, 0.5]
    points = np.concatenate(clouds)
    labels = np.repeat([0, 1, 2], [300, 200, 100])
    brute = labels[np.linalg.norm(queries[:, None] - points[None], axis=-1).argmin(axis=1)]
    np.testing.assert_array_equal(assign_to_objects(queries, clouds, block_elements=1000), brute)


def test_model_points_and_table_grid() -> None:
    size = np.array([0.04, 0.06, 0.08])
    points = model_points(box(tuple(size)), 0.008)
    assert points.dtype == np.float32
    assert (np.abs(points) <= size / 2 + 1e-6).all()
    # About one point per 8 mm voxel of the surface (area 0.0208 m^2 -> ~325 voxel faces).
    area = 2 * (size[0] * size[1] + size[1] * size[2] + size[0] * size[2])
    assert 0.7 * area / 0.008**2 < len(points) < 2.0 * area / 0.008**2
    table = make_table_points(T_CAM_TABLE)
    assert table.shape == (125 * 125 * 6, 3)
    in_table = (table - T_CAM_TABLE[:3, 3]) @ T_CAM_TABLE[:3, :3]
    np.testing.assert_allclose(in_table.min(axis=0), [-0.5, -0.5, -0.05], atol=1e-12)
    np.testing.assert_allclose(in_table.max(axis=0), [0.5, 0.5, 0.0], atol=1e-12)


@pytest.mark.parametrize("bad", [{"top_k": 0}, {"max_per_object": 1.5}, {"mu_levels": (0.4, 0.2)},
                                 {"mu_levels": ()}, {"max_width": 0.0}, {"empty_threshold": -1}])
def test_config_rejects_bad_values(bad: dict) -> None:
    with pytest.raises(ValueError, match=next(iter(bad))):
        EvalConfig(**bad)


def test_result_type_holds_arrays(frame: EvalFrame) -> None:
    result = evaluate_frame(hand_made_grasps(), frame)
    assert isinstance(result, FrameResult)
    assert result.mu.dtype == np.float32 and result.object_ids.dtype == np.int64
    assert result.precision.dtype == np.float64
