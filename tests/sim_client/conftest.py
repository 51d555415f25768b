"""A lone box on the table and hand-made top-down grasps: the physics tests' fixtures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from graspd.core.grasp_set import GraspSet
from graspd.sim_client.objects import ObjectModel, primitive_model
from graspd.sim_client.scene import Scene

DOWN = np.array([0.0, 0.0, -1.0])


@pytest.fixture(scope="session")
def box_model(tmp_path_factory) -> ObjectModel:
    """Primitive 0: a box, 3.4 x 5.8 x 3.6 cm (generated, seed 0)."""
    return primitive_model(0, cache_dir=tmp_path_factory.mktemp("primitives"))


def box_extents(model: ObjectModel) -> np.ndarray:
    return trimesh.load(Path(model.mesh), force="mesh").extents * model.scale


def place_on_table(scene: Scene, model: ObjectModel) -> int:
    """The object at the table centre, resting on its face, settled; returns its instance id."""
    T = np.eye(4)
    T[2, 3] = box_extents(model)[2] / 2 + 0.001
    instance_id = scene.add_object(model, T)
    scene.settle()
    return instance_id


def top_grasp(contact: np.ndarray, closing: np.ndarray, width: float, depth: float = 0.01,
              approach: np.ndarray = DOWN) -> GraspSet:
    """One grasp whose contact line (translation + depth * approach) passes through ``contact``."""
    approach = np.asarray(approach, dtype=np.float64) / np.linalg.norm(approach)
    closing = np.asarray(closing, dtype=np.float64)
    R = np.stack([approach, closing, np.cross(approach, closing)], axis=1)
    t = np.asarray(contact, dtype=np.float64) - depth * approach
    return GraspSet.from_components(translations=t[None], rotations=R[None], widths=width, depths=depth)


def box_top_grasp(scene: Scene, model: ObjectModel, instance_id: int, offset_x: float = 0.0) -> GraspSet:
    """A top-down grasp across the box's narrow side, pads 1.5 cm below its top face."""
    extents = box_extents(model)
    top = scene.client.getAABB(scene.object(instance_id).body_id)[1][2]
    narrow = 0 if extents[0] < extents[1] else 1
    closing = np.eye(3)[narrow]
    return top_grasp(np.array([offset_x, 0.0, top - 0.015]), closing, extents[narrow] + 0.01)
