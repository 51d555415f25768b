"""The Panda hand executes grasps in pybullet: credible physics on a lone box."""

from __future__ import annotations

import numpy as np
import pytest

from graspd.sim_client.grasp_execution import COLLISION, SUCCESS, ExecutionConfig, execute_grasp
from graspd.sim_client.panda_hand import hand_poses
from graspd.sim_client.scene import Scene

from .conftest import box_top_grasp, place_on_table


def run_box_grasp(box_model, offset_x: float = 0.0):
    with Scene() as scene:
        instance_id = place_on_table(scene, box_model)
        grasp = box_top_grasp(scene, box_model, instance_id, offset_x)
        result = execute_grasp(scene, hand_poses(grasp)[0], float(grasp.widths[0]))
        remaining = scene.object(instance_id).T_world_obj.copy()
    return result, remaining


def test_a_top_grasp_on_a_lone_box_lifts_it(box_model):
    result, pose = run_box_grasp(box_model)
    assert result.outcome == SUCCESS and result.held == (1,) and result.touched == (1,)
    assert pose[2, 3] > ExecutionConfig().held_clearance  # the box hangs in the hand, clear of the table
    assert 0.02 < result.opening < 0.04  # closed on the box's 3.4 cm side, not through it


def test_the_same_grasp_3_cm_off_the_box_fails(box_model):
    result, pose = run_box_grasp(box_model, offset_x=0.03)
    assert result.outcome != SUCCESS and result.held == ()
    assert result.outcome == COLLISION and result.touched == (1,)  # a finger lands on the box's top
    assert pose[2, 3] < 0.05  # the box is still on the table


def test_the_same_grasp_gives_the_same_outcome_and_poses(box_model):
    first, second = run_box_grasp(box_model), run_box_grasp(box_model)
    assert first[0] == second[0]
    np.testing.assert_array_equal(first[1], second[1])


def test_a_grasp_in_thin_air_grasps_nothing(box_model):
    result, _ = run_box_grasp(box_model, offset_x=0.12)
    assert result.outcome == "nothing_grasped" and result.opening < 0.001


@pytest.mark.parametrize("field", ["pregrasp_distance", "hold_time", "finger_force"])
def test_config_refuses_non_positive_values(field):
    with pytest.raises(ValueError, match=field):
        ExecutionConfig(**{field: 0.0})
