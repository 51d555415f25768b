"""The python-fcl planning-scene check of the Panda hand: table, cloud, approach."""

from __future__ import annotations

import numpy as np
import pytest

from graspd.sim_client.hand_collision import HandCheckConfig, HandCollisionChecker, thin_points
from graspd.sim_client.panda_hand import hand_poses

from .conftest import top_grasp

Y = np.array([0.0, 1.0, 0.0])


def pose_with_pads_at(z: float, x: float = 0.0) -> np.ndarray:
    return hand_poses(top_grasp(np.array([x, 0.0, z]), Y, 0.04))[0]


def test_fingers_in_the_table_are_rejected_and_the_same_grasp_higher_passes():
    checker = HandCollisionChecker(np.zeros((0, 3)))
    # The fingertips reach ~7 mm past the pads: pads 3 mm up put the tips 4 mm into the table.
    hit = checker.approach_collision(pose_with_pads_at(0.003), 0.04, 0.10)
    assert hit is not None and hit[0] == 0.0 and "finger" in hit[1] and hit[2] == "table"
    assert checker.approach_collision(pose_with_pads_at(0.012), 0.04, 0.10) is None


def test_a_point_deep_inside_the_palm_collides():
    """Convex parts against the cloud are a volume test, not a surface one."""
    T = pose_with_pads_at(0.3)
    palm_centre = T[:3, 3] + 0.02 * T[:3, 2]  # the hand mesh spans z -0.026 .. 0.066
    checker = HandCollisionChecker(palm_centre[None])
    assert checker.collision(T, 0.04) == ("panda_hand", "cloud")
    assert checker.collision(pose_with_pads_at(0.3, x=0.2), 0.04) is None


def test_an_obstacle_on_the_way_in_is_found_with_its_distance():
    """A point 4 cm above the palm's back at the grasp blocks the way in, not the grasp pose."""
    T = pose_with_pads_at(0.2)
    # The flange is 10.5 cm above the pads and the palm's back 2.6 cm behind the flange.
    obstacle = np.array([[0.0, 0.02, 0.2 + 0.105 + 0.026 + 0.04]])
    checker = HandCollisionChecker(obstacle)
    assert checker.collision(T, 0.04) is None
    distance, link, what = checker.approach_collision(T, 0.04, 0.10)
    assert what == "cloud" and 0.055 <= distance <= 0.10


def test_an_object_between_the_open_fingers_passes_and_a_narrow_opening_does_not():
    rng = np.random.default_rng(0)
    cube = rng.uniform([-0.015, -0.015, 0.0], [0.015, 0.015, 0.03], (3000, 3))  # a 3 cm cube's volume
    checker = HandCollisionChecker(cube)
    T = pose_with_pads_at(0.015)
    assert checker.approach_collision(T, 0.05, 0.10) is None
    assert checker.approach_collision(T, 0.02, 0.10) is not None


def test_thin_points_keeps_one_point_per_voxel_and_drops_non_finite():
    points = np.array([[0.0, 0.0, 0.0], [0.001, 0.001, 0.001], [0.01, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    np.testing.assert_array_equal(thin_points(points, 0.003), points[[0, 2]])


@pytest.mark.parametrize("field", ["voxel_size", "point_size", "approach_step"])
def test_config_refuses_non_positive_sizes(field):
    with pytest.raises(ValueError, match=field):
        HandCheckConfig(**{field: 0.0})
