from __future__ import annotations

import numpy as np
import pytest
import torch

from graspd.core.discretisation import (
    DEPTHS,
    NUM_ANGLES,
    NUM_DEPTHS,
    fibonacci_views,
    inplane_angles,
    rotation_from_approach,
)
from graspd.core.grasp_set import GraspSet
from graspd.models.decode import RANK_DISCOUNT, WIDTH_LABEL_SCALE, WIDTH_MARGIN, decode_grasps, fit_to_stroke


def _outputs(B: int, M: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    xyz = torch.rand(B, M, 3, generator=g)
    views = torch.randint(0, 300, (B, M), generator=g)
    score = torch.rand(B, M, NUM_ANGLES, NUM_DEPTHS, generator=g) * 0.5
    width = torch.rand(B, M, NUM_ANGLES, NUM_DEPTHS, generator=g) * 0.8
    return xyz, views, score, width


def test_hand_built_scores_decode_to_the_expected_bin() -> None:
    xyz, views, score, width = _outputs(2, 3)
    score[1, 2, 5, 2] = 0.9
    width[1, 2, 5, 2] = 0.5
    sets = decode_grasps(xyz, views, score, width)
    assert len(sets) == 2 and all(isinstance(s, GraspSet) and len(s) == 3 for s in sets)
    grasp = sets[1][2]
    assert grasp.scores[0] == pytest.approx(0.9)
    assert grasp.depths[0] == pytest.approx(DEPTHS[2])
    assert grasp.widths[0] == pytest.approx(WIDTH_MARGIN * 0.5 / WIDTH_LABEL_SCALE)
    assert grasp.heights[0] == pytest.approx(0.02)
    assert grasp.object_ids[0] == -1
    np.testing.assert_allclose(grasp.translations[0], xyz[1, 2].numpy())
    want = rotation_from_approach(-fibonacci_views()[views[1, 2]], inplane_angles()[5])
    np.testing.assert_array_equal(grasp.rotations[0], want)


def test_every_seed_matches_a_per_seed_reference() -> None:
    xyz, views, score, width = _outputs(2, 40, seed=1)
    width[0, :5] = -1.0  # clamps to 0
    width[1, :5] = 3.0  # clamps to max_width
    sets = decode_grasps(xyz, views, score, width, object_ids=torch.arange(80).view(2, 40))
    for b in range(2):
        for m in range(40):
            a, d = divmod(int(score[b, m].flatten().argmax()), NUM_DEPTHS)
            w = float(np.clip(1.2 * float(width[b, m, a, d]) / 10.0, 0.0, 0.1))
            row = sets[b].array[m]
            assert row[1] == pytest.approx(w, abs=1e-7) and row[3] == pytest.approx(DEPTHS[d])
            assert row[0] == pytest.approx(float(score[b, m, a, d])) and row[16] == b * 40 + m
            R = rotation_from_approach(-fibonacci_views()[views[b, m]], inplane_angles()[a])
            np.testing.assert_array_equal(row[4:13], R.reshape(9))
    assert np.all(sets[0].widths[:5] == 0) and np.allclose(sets[1].widths[:5], 0.1)


def test_decode_rejects_bad_inputs() -> None:
    xyz, views, score, width = _outputs(1, 4)
    with pytest.raises(ValueError, match="view_index"):
        decode_grasps(xyz, views + 300, score, width)
    with pytest.raises(ValueError, match="score and width"):
        decode_grasps(xyz, views, score, width[..., :2])


def _reference_angles(score: torch.Tensor, count: int, separation: int) -> list[tuple[int, int]]:
    """(angle, depth) bins of one seed by the rule written out: the best bin, then greedily the
    best angle at circular distance >= separation from all taken, at its best depth."""
    A = score.shape[0]
    a, d = divmod(int(score.flatten().argmax()), score.shape[1])
    picked = [(a, d)]
    while len(picked) < count:
        free = [j for j in range(A) if all(min((j - p) % A, (p - j) % A) >= separation for p, _ in picked)]
        if not free:
            break
        j = max(free, key=lambda j: (float(score[j].max()), -j))
        picked.append((j, int(score[j].argmax())))
    return picked


@pytest.mark.parametrize(("count", "separation"), [(2, 2), (3, 2), (6, 3), (12, 1)])
def test_several_angles_per_seed_match_the_rule(count: int, separation: int) -> None:
    xyz, views, score, width = _outputs(2, 30, seed=2)
    ids = torch.arange(60).view(2, 30)
    sets = decode_grasps(xyz, views, score, width, object_ids=ids, grasps_per_seed=count,
                         angle_separation=separation)
    single = decode_grasps(xyz, views, score, width, object_ids=ids)
    for b in range(2):
        # The first 30 rows are the one-per-seed decode, bit for bit.
        np.testing.assert_array_equal(sets[b].array[:30], single[b].array)
        expected = [_reference_angles(score[b, m], count, separation) for m in range(30)]
        rows = [(rank, m) for rank in range(count) for m in range(30) if rank < len(expected[m])]
        assert len(sets[b]) == len(rows)
        for row, (rank, m) in zip(sets[b].array, rows, strict=True):
            a, d = expected[m][rank]
            assert row[0] == pytest.approx(float(score[b, m, a, d]) * RANK_DISCOUNT**rank)
            assert row[3] == pytest.approx(DEPTHS[d]) and row[16] == b * 30 + m
            np.testing.assert_array_equal(row[13:16], xyz[b, m].numpy())
            R = rotation_from_approach(-fibonacci_views()[views[b, m]], inplane_angles()[a])
            np.testing.assert_array_equal(row[4:13], R.reshape(9))


def test_grasps_of_one_seed_survive_grasp_nms() -> None:
    xyz, views, score, width = _outputs(1, 1, seed=3)
    grasps = decode_grasps(xyz, views, score, width, grasps_per_seed=4)[0]
    # 12 angles taken greedily 3 bins apart: 3 or 4 fit, each 45 degrees or more from the others.
    assert 3 <= len(grasps) <= 4
    assert len(grasps.nms()) == len(grasps)


def test_grasps_per_seed_is_checked() -> None:
    xyz, views, score, width = _outputs(1, 2)
    with pytest.raises(ValueError, match="grasps_per_seed"):
        decode_grasps(xyz, views, score, width, grasps_per_seed=0)


def test_a_narrower_stroke_clamps_the_margin_and_drops_only_what_does_not_fit() -> None:
    # Decoded widths carry the 1.2 margin: 0.09 is an object 0.075 wide, which an 8 cm
    # stroke holds; 0.1 is 0.083 wide, which it does not.
    widths = np.array([0.05, 0.08, 0.09, 0.096, 0.0961, 0.1], dtype=np.float32)
    grasps = GraspSet.from_components(translations=np.zeros((6, 3)), rotations=np.eye(3)[None].repeat(6, 0),
                                      widths=widths, depths=0.01, scores=np.arange(6, dtype=np.float32))
    fitted = fit_to_stroke(grasps, 0.08)
    np.testing.assert_array_equal(fitted.scores, [0, 1, 2, 3])  # the two too wide dropped
    np.testing.assert_allclose(fitted.widths, [0.05, 0.08, 0.08, 0.08])
    np.testing.assert_array_equal(fitted.array[:, 2:], grasps.array[:4, 2:])  # nothing else moves
    assert len(fit_to_stroke(GraspSet(), 0.08)) == 0
