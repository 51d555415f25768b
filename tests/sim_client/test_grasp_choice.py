"""Which grasp the Panda executes: reach (approach angle), width, then the fcl check."""

from __future__ import annotations

import numpy as np
import pytest

from graspd.core.grasp_set import GraspSet
from graspd.sim_client.grasp_choice import ChoiceConfig, approach_angles_deg, choose_grasp
from graspd.sim_client.hand_collision import HandCollisionChecker, fingertip_reach
from graspd.sim_client.panda_hand import hand_poses

from .conftest import top_grasp

Y = np.array([0.0, 1.0, 0.0])


def tilted(angle_deg: float, z: float = 0.2, width: float = 0.04, score: float = 1.0) -> GraspSet:
    a = np.radians(angle_deg)
    grasp = top_grasp(np.array([0.0, 0.0, z]), Y, width, approach=np.array([np.sin(a), 0.0, -np.cos(a)]))
    return grasp.with_scores(np.array([score], dtype=np.float32))


def test_approach_angles_are_measured_from_world_down():
    grasps = GraspSet.concatenate([tilted(0), tilted(45), tilted(90), tilted(180)])
    np.testing.assert_allclose(approach_angles_deg(grasps), [0, 45, 90, 180], atol=1e-4)


def test_the_best_scored_grasp_that_passes_every_filter_is_chosen():
    grasps = GraspSet.concatenate([
        tilted(75, score=0.9),              # beyond the 60 degree cone
        tilted(10, width=0.09, score=0.8),  # wider than the Panda's 8 cm
        tilted(0, z=-0.002, score=0.7),     # the contact line below the table top
        tilted(20, score=0.6),              # the one
        tilted(0, score=0.5),
    ])
    choice = choose_grasp(grasps, HandCollisionChecker(np.zeros((0, 3))))
    assert choice.index == 3 and choice.opening == pytest.approx(0.08)  # nothing near: fully open
    assert choice.rejected == {"approach_angle": 1, "width": 1, "collision": 1}
    np.testing.assert_allclose(choice.T_world_hand, hand_poses(grasps[3])[0])


def test_the_fingers_open_to_the_grasps_width_where_the_full_stroke_would_collide():
    """Neighbours 5.5 cm either side of the contact line: an 8 cm opening puts the fingers in
    them, the grasp's own 4 cm does not (the walls end below the palm)."""
    rng = np.random.default_rng(0)
    walls = [rng.uniform([-0.02, y - 0.002, 0.19], [0.02, y + 0.002, 0.225], (500, 3))
             for y in (-0.055, 0.055)]
    checker = HandCollisionChecker(np.concatenate(walls))
    choice = choose_grasp(tilted(0, z=0.2, width=0.04), checker)
    assert choice.index == 0 and choice.opening == pytest.approx(0.04)
    narrow = choose_grasp(tilted(0, z=0.2, width=0.04), checker, ChoiceConfig(open_wide=False))
    assert narrow.opening == pytest.approx(0.04)
    assert choose_grasp(tilted(0, z=0.2, width=0.07), checker).index is None


def test_a_grasp_near_the_table_backs_off_until_the_fingertips_clear_it():
    """Pads 3 mm above the table put the tips 4.2 mm into it: the least step back that clears
    the table is taken (4 of 6 steps of 1.2 mm); the tips on the line (7.2 mm) is the most."""
    checker = HandCollisionChecker(np.zeros((0, 3)))
    grasp = tilted(0, z=0.003)
    choice = choose_grasp(grasp, checker)
    step = fingertip_reach() / ChoiceConfig().pad_shift_steps
    assert choice.index == 0 and choice.pad_shift == pytest.approx(4 * step)
    nominal = hand_poses(grasp)[0]
    np.testing.assert_allclose(choice.T_world_hand[:3, 3], nominal[:3, 3] + [0, 0, 4 * step])
    assert choose_grasp(tilted(0, z=-0.002), checker).index is None  # the line under the table top
    assert choose_grasp(grasp, checker, ChoiceConfig(pad_shift_steps=0)).index is None
    assert choose_grasp(tilted(0, z=0.02), checker).pad_shift == 0.0


def test_asked_to_deepen_the_hand_goes_as_deep_as_the_scene_allows_first():
    """A grasp 1 cm into the top of a 6 cm box standing 10 cm tall: nothing beside the box
    stops the fingers, the palm does: 2.5 cm deeper is the deepest step whose palm clears
    the box's top (3 cm would put it on it); a grasp 2 cm over an empty table goes only as
    deep as the table lets the fingertips (5 mm steps)."""
    rng = np.random.default_rng(0)
    top = np.c_[rng.uniform(-0.03, 0.03, (600, 2)), np.full(600, 0.1)]
    sides = np.concatenate([np.c_[rng.uniform(-0.03, 0.03, 300), np.full(300, y), rng.uniform(0, 0.1, 300)]
                            for y in (-0.03, 0.03)])
    checker = HandCollisionChecker(np.concatenate([top, sides]))
    grasp = top_grasp(np.array([0.0, 0.0, 0.09]), Y, 0.06)
    deepen = ChoiceConfig(deepen=0.03)
    choice = choose_grasp(grasp, checker, deepen)
    assert choice.index == 0 and choice.pad_shift == pytest.approx(-0.025)
    nominal = hand_poses(grasp)[0]
    np.testing.assert_allclose(choice.T_world_hand[:3, 3], nominal[:3, 3] - [0, 0, 0.025], atol=1e-9)
    palm_on_top = nominal.copy()
    palm_on_top[2, 3] -= 0.03
    assert checker.collision(palm_on_top, 0.08) is not None
    flat = choose_grasp(tilted(0, z=0.02), HandCollisionChecker(np.zeros((0, 3))), deepen)
    reach = fingertip_reach()
    assert flat.pad_shift == pytest.approx(-0.005 * np.floor((0.02 - reach) / 0.005))  # tips above the table
    assert 0.02 + flat.pad_shift - reach >= 0
    assert choose_grasp(grasp, checker).pad_shift == 0.0  # the default: the grasp's own depth


def test_a_wider_cone_admits_the_side_grasp_and_nothing_passing_is_none():
    grasps = tilted(75, score=0.9)
    checker = HandCollisionChecker(np.zeros((0, 3)))
    assert choose_grasp(grasps, checker, ChoiceConfig(max_approach_angle_deg=80)).index == 0
    none = choose_grasp(grasps, checker)
    assert none.index is None and none.T_world_hand is None and none.rejected["approach_angle"] == 1


@pytest.mark.parametrize("kwargs", [{"max_approach_angle_deg": 0}, {"max_approach_angle_deg": 181},
                                    {"max_width": -0.01}, {"pregrasp_distance": 0}, {"pad_shift_steps": -1},
                                    {"deepen": -0.01}, {"deepen": 0.2}, {"deepen_steps": -1}])
def test_config_refuses_out_of_range_values(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        ChoiceConfig(**kwargs)
