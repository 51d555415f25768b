"""A planner a user could plug in with --planner: a top-down grasp over the highest point seen."""

from __future__ import annotations

import numpy as np

from graspd.core.grasp_set import GraspSet
from graspd.sim_client.observation import Observation

GRASP_BELOW_TOP = 0.015  # m: the contact line this far under the highest point


def highest_point(observation: Observation) -> GraspSet:
    """One world-frame grasp: approach straight down, closing along world x, fingers wide open."""
    points = observation.points_world()
    top = points[np.argmax(points[:, 2])]
    contact = top - [0.0, 0.0, GRASP_BELOW_TOP]
    approach, closing = np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0])
    R = np.stack([approach, closing, np.cross(approach, closing)], axis=1)
    depth = 0.01
    t = contact - depth * R[:, 0]
    return GraspSet.from_components(translations=t[None], rotations=R[None], widths=0.08, depths=depth)
