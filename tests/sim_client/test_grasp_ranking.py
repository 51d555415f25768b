"""The hand's ranking: the planner's score with the centre, gravity and width terms."""

from __future__ import annotations

import numpy as np
import pytest

from graspd.client.segments import Segment, summarize_segments
from graspd.core.grasp_set import GraspSet
from graspd.sim_client.grasp_choice import ChoiceConfig, choose_grasp
from graspd.sim_client.grasp_ranking import RankingWeights, rank_scores, weight_levers
from graspd.sim_client.hand_collision import HandCollisionChecker

from .conftest import top_grasp

Y = np.array([0.0, 1.0, 0.0])
DOWN = np.array([0.0, 0.0, -1.0])
BOTTLE = Segment(1, 500, np.array([0.0, 0.0, 0.1]), np.array([-0.04, -0.04, 0.0]),
                 np.array([0.04, 0.04, 0.2]))


def on_bottle(x: float, z: float = 0.1, width: float = 0.06, score: float = 0.8,
              approach: np.ndarray = DOWN) -> GraspSet:
    grasp = top_grasp(np.array([x, 0.0, z]), Y, width, approach=approach)
    array = grasp.with_scores(np.array([score], dtype=np.float32)).array.copy()
    array[:, -1] = BOTTLE.id
    return GraspSet(array)


def test_a_grasp_through_the_centroid_beats_an_equal_score_one_at_the_rim():
    grasps = GraspSet.concatenate([on_bottle(0.035), on_bottle(0.0)])
    np.testing.assert_allclose(weight_levers(grasps, [BOTTLE]), [0.035, 0.0], atol=1e-6)
    rank = rank_scores(grasps, [BOTTLE])
    assert rank[1] > rank[0]
    choice = choose_grasp(grasps, HandCollisionChecker(np.zeros((0, 3))), segments=(BOTTLE,))
    assert choice.index == 1
    plain = choose_grasp(grasps, HandCollisionChecker(np.zeros((0, 3))), ChoiceConfig(ranking=None),
                         segments=(BOTTLE,))
    assert plain.index == 0  # the planner's order: the first of equal scores


def test_the_lever_is_horizontal_along_the_closing_axis_too():
    """A grip 3 cm along the closing axis from the centroid is a 3 cm lever of the weight (one
    pad then lifts more than half of it); a centroid straight below the grip hangs from it."""
    grasp = on_bottle(0.0)
    along = grasp.array.copy()
    along[:, 13:16] += [0.0, 0.03, 0.0]  # the translation, 3 cm along the closing axis (y)
    above = grasp.array.copy()
    above[:, 13:16] += [0.0, 0.0, 0.08]  # 8 cm higher: the centroid hangs below the grip
    levers = weight_levers(GraspSet(np.concatenate([along, above])), [BOTTLE])
    np.testing.assert_allclose(levers, [0.03, 0.0], atol=1e-6)
    rank = rank_scores(GraspSet(np.concatenate([grasp.array, along])), [BOTTLE])
    assert rank[0] > rank[1]


def test_gravity_and_width_terms_and_grasps_without_a_segment():
    tilted = on_bottle(0.0, approach=np.array([np.sin(np.radians(50)), 0.0, -np.cos(np.radians(50))]))
    wide = on_bottle(0.0, width=0.078)
    unknown = on_bottle(0.035)
    unknown.array[:, -1] = -1
    rank = rank_scores(GraspSet.concatenate([on_bottle(0.0), tilted, wide, unknown]), [BOTTLE])
    w = RankingWeights()
    assert rank[0] == pytest.approx(0.8)
    tilt = (1 - np.cos(np.radians(50))) / (1 - np.cos(np.radians(60)))
    assert rank[1] == pytest.approx(0.8 * (1 - w.gravity * tilt), abs=1e-5)
    assert rank[2] == pytest.approx(0.8 * (1 - w.width * 0.8), abs=1e-4)
    assert rank[3] == pytest.approx(0.8)  # no segment: no centre term
    off = rank_scores(GraspSet.concatenate([on_bottle(0.0), tilted]), [BOTTLE], RankingWeights(0, 0, 0))
    np.testing.assert_allclose(off, [0.8, 0.8])


def test_no_penalty_lifts_a_grasp_the_detector_doubts():
    doubted = on_bottle(0.0, score=0.05)
    rim = on_bottle(0.035, score=0.5, approach=np.array([np.sin(1.0), 0.0, -np.cos(1.0)]))
    rank = rank_scores(GraspSet.concatenate([doubted, rim]), [BOTTLE], RankingWeights(0.5, 0.5, 0.5))
    assert rank[1] > rank[0]


def test_a_small_objects_centre_term_fades():
    small = Segment(1, 50, np.zeros(3), np.full(3, -0.01), np.full(3, 0.01))
    grasp = on_bottle(0.01, z=0.0)
    expected = 0.8 * (1 - RankingWeights().centre * 0.2)
    assert rank_scores(grasp, [small])[0] == pytest.approx(expected, abs=1e-5)


def test_segments_summarise_labelled_points_in_a_frame():
    points = np.array([[0, 0, 0], [2, 0, 0], [5, 5, 5], [9, 9, 9]], dtype=np.float32)
    segments = summarize_segments(points, np.array([1, 1, 2, 0]))
    assert [s.id for s in segments] == [1, 2] and [s.num_points for s in segments] == [2, 1]
    np.testing.assert_allclose(segments[0].centroid, [1, 0, 0])
    np.testing.assert_allclose(segments[0].extent, [2, 0, 0])
    T = np.eye(4)
    T[:3, 3] = [0, 0, 1]
    np.testing.assert_allclose(summarize_segments(points, np.array([1, 1, 2, 0]), T)[1].centroid, [5, 5, 6])


@pytest.mark.parametrize("field", ["centre", "gravity", "width"])
def test_weights_refuse_values_outside_the_unit_interval(field):
    for value in (-0.1, 1.5):
        with pytest.raises(ValueError, match=field):
            RankingWeights(**{field: value})
