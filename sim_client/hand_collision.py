"""The planning-scene check of a Panda grasp with python-fcl, as a controller (MoveIt's FCL) runs it.

The hand is its three collision meshes from pybullet_data (palm and two fingers), each as
its convex hull, which is what pybullet simulates too; the scene is the table (a box below
z = 0), the observed cloud, each point a small tetrahedron in one BVH, and, where
``HandCheckConfig.shadow`` is set, the space the cameras cannot see behind the observed
surfaces (``sim_client.occupancy``), each voxel a tetrahedron spanning it. A grasp passes
when the hand, its fingers open at the grasp's width, touches neither at the pre-grasp pose,
at poses along the approach no further apart than ``approach_step``, and at the grasp pose.
A convex part against a triangle is a volume test (GJK), so a point deep inside the palm
counts as a collision, not only one on its surface.
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass

import fcl
import numpy as np
import trimesh

from graspd.core.transforms import transform_points
from graspd.sim_client.objects import rotation_from_rpy
from graspd.sim_client.observation import Observation
from graspd.sim_client.occupancy import DepthView, ShadowConfig, shadow_voxels
from graspd.sim_client.panda_hand import hand_urdf

TABLE_HALF_SIZE = 1.5  # m: the planning scene's table, the simulated one's size (scene.py)
# Points lower than this are the table as far as the camera can tell (2.5 sigma of the depth
# noise at 0.75 m, rendering.py); the table box stands for them, and the BVH is 4x smaller.
TABLE_POINT_HEIGHT = 0.005  # m


@dataclass(frozen=True)
class HandCheckConfig:
    """voxel_size: the cloud is thinned to one point per voxel of this edge (m); point_size:
    the edge of the tetrahedron that stands for each point (m); approach_step: the largest
    gap between checked poses along the approach (m), under the fingers' 2 cm width;
    shadow: the unseen space behind observed surfaces counted as occupied (None: the
    observed cloud only)."""

    voxel_size: float = 0.003
    point_size: float = 0.002
    approach_step: float = 0.005
    shadow: ShadowConfig | None = ShadowConfig()

    def __post_init__(self) -> None:
        for name in ("voxel_size", "point_size", "approach_step"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0):
                raise ValueError(f"HandCheckConfig.{name} must be a positive number, got {value!r}")


@dataclass(frozen=True)
class _Part:
    name: str
    geometry: fcl.Convex
    vertices: np.ndarray  # (V, 3) the hull's vertices in its collision frame
    T_link_part: np.ndarray  # (4, 4) collision origin in its link frame
    joint_origin: np.ndarray  # (3,) the link's joint origin in the hand frame (palm: 0)
    joint_axis: np.ndarray  # (3,) its prismatic axis (palm: 0)


@functools.lru_cache(maxsize=1)
def _hand_parts() -> tuple[_Part, ...]:
    """The palm and fingers from the hand URDF: convex hulls and where they sit."""
    path, _ = hand_urdf()
    root = ET.parse(path).getroot()
    joints = {j.find("child").get("link"): j for j in root.findall("joint")}
    parts = []
    for link in root.findall("link"):
        collision = link.find("collision")
        if collision is None:
            continue
        hull = trimesh.load(collision.find("geometry/mesh").get("filename"), force="mesh").convex_hull
        faces = np.hstack([np.full((len(hull.faces), 1), 3), hull.faces]).ravel()
        vertices = np.asarray(hull.vertices, dtype=np.float64)
        geometry = fcl.Convex(vertices, len(hull.faces), faces)
        parts.append(_Part(link.get("name"), geometry, vertices, _origin(collision.find("origin")),
                           *_joint(joints.get(link.get("name")))))
    return tuple(parts)


def _origin(element: ET.Element | None) -> np.ndarray:
    T = np.eye(4)
    if element is not None:
        T[:3, :3] = rotation_from_rpy(*(float(v) for v in element.get("rpy", "0 0 0").split()))
        T[:3, 3] = [float(v) for v in element.get("xyz", "0 0 0").split()]
    return T


def _joint(joint: ET.Element | None) -> tuple[np.ndarray, np.ndarray]:
    if joint is None:
        return np.zeros(3), np.zeros(3)
    axis = joint.find("axis")
    return (_origin(joint.find("origin"))[:3, 3],
            np.array([float(v) for v in (axis.get("xyz") if axis is not None else "0 0 0").split()]))


def hand_part_poses(T_world_hand: np.ndarray, opening: float) -> list[tuple[str, np.ndarray]]:
    """(link name, (4, 4) world pose of its collision hull) with the fingers ``opening`` apart."""
    out = []
    for part in _hand_parts():
        T_hand_link = np.eye(4)
        T_hand_link[:3, 3] = part.joint_origin + 0.5 * opening * part.joint_axis
        out.append((part.name, T_world_hand @ T_hand_link @ part.T_link_part))
    return out


@functools.lru_cache(maxsize=1)
def fingertip_reach() -> float:
    """How far the fingertips reach past the pad centre along the approach, metres (~7 mm)."""
    tips = max(float(transform_points(T, part.vertices)[:, 2].max())
               for part, (_, T) in zip(_hand_parts(), hand_part_poses(np.eye(4), 0.0), strict=True)
               if part.joint_axis.any())
    return tips - hand_urdf()[1].pad_offset


def thin_points(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """One point (the first) per occupied voxel of ``voxel_size`` metres; (M, 3) float64."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    points = points[np.isfinite(points).all(axis=1)]
    _, first = np.unique(np.floor(points / voxel_size).astype(np.int64), axis=0, return_index=True)
    return points[np.sort(first)]


def _point_cloud_bvh(points: np.ndarray, size: float) -> fcl.BVHModel:
    """A regular tetrahedron of edge ``size`` centred on each point, all in one BVH."""
    corners = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=np.float64)
    corners *= size / 2**1.5  # the corners of a cube of edge a span a tetrahedron of edge a sqrt(2)
    vertices = (points[:, None, :] + corners[None]).reshape(-1, 3)
    base = 4 * np.arange(len(points))[:, None, None]
    triangles = (base + np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])[None]).reshape(-1, 3)
    model = fcl.BVHModel()
    model.beginModel(len(vertices), len(triangles))
    model.addSubModel(vertices, triangles.astype(np.int64))
    model.endModel()
    return model


class HandCollisionChecker:
    """fcl planning scene: the table (top at z = 0), an observed cloud, world frame (N, 3), and
    optionally the centres of unseen voxels of edge ``unseen_voxel_size`` (M, 3)."""

    def __init__(self, points_world: np.ndarray, config: HandCheckConfig = HandCheckConfig(),
                 unseen_world: np.ndarray | None = None, unseen_voxel_size: float = 0.0) -> None:
        self.config = config
        points = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        self.points = thin_points(points[points[:, 2] > TABLE_POINT_HEIGHT], config.voxel_size)
        self.unseen = np.zeros((0, 3)) if unseen_world is None else np.asarray(unseen_world, np.float64)
        self.scene: list[tuple[str, fcl.CollisionObject]] = [
            ("table", fcl.CollisionObject(fcl.Box(2 * TABLE_HALF_SIZE, 2 * TABLE_HALF_SIZE, 0.1),
                                          fcl.Transform(np.array([0.0, 0.0, -0.05]))))]
        if len(self.points):
            cloud = _point_cloud_bvh(self.points, config.point_size)
            self.scene.append(("cloud", fcl.CollisionObject(cloud)))
        if len(self.unseen):
            # A tetrahedron of edge a sqrt(2) has its corners on four corners of the voxel of edge a.
            unseen = _point_cloud_bvh(self.unseen, unseen_voxel_size * np.sqrt(2.0))
            self.scene.append(("unseen", fcl.CollisionObject(unseen)))
        self._hand = {part.name: fcl.CollisionObject(part.geometry) for part in _hand_parts()}

    @classmethod
    def from_observations(cls, observations: Sequence[Observation],
                          config: HandCheckConfig = HandCheckConfig()) -> HandCollisionChecker:
        """The planning scene of one or more views of the scene as it is: their clouds and, with
        ``config.shadow``, what no view sees behind their surfaces (``occupancy``)."""
        points = np.concatenate([o.points_world() for o in observations])
        if config.shadow is None:
            return cls(points, config)
        surface = points[points[:, 2] > TABLE_POINT_HEIGHT]
        views = [DepthView(o.depth, o.intrinsics, o.T_world_cam) for o in observations]
        unseen = shadow_voxels(views, surface, config.shadow)
        return cls(points, config, unseen, config.shadow.voxel_size)

    def collision(self, T_world_hand: np.ndarray, opening: float) -> tuple[str, str] | None:
        """(hand link, "table" | "cloud" | "unseen") of the hand's first collision at one pose, else None."""
        request = fcl.CollisionRequest()
        for name, T in hand_part_poses(np.asarray(T_world_hand, dtype=np.float64), opening):
            part = self._hand[name]
            part.setTransform(fcl.Transform(T[:3, :3], T[:3, 3]))
            for scene_name, obstacle in self.scene:
                if fcl.collide(part, obstacle, request, fcl.CollisionResult()):
                    return name, scene_name
        return None

    def approach_collision(self, T_world_hand: np.ndarray, opening: float,
                           pregrasp_distance: float) -> tuple[float, str, str] | None:
        """Check the pre-grasp pose, the approach and the grasp pose (T_world_hand, (4, 4)).

        Returns (distance before the grasp pose, hand link, obstacle) of the first collision
        met coming in from the pre-grasp pose, or None when the whole approach is free.
        """
        T_world_hand = np.asarray(T_world_hand, dtype=np.float64)
        approach = T_world_hand[:3, 2]
        steps = max(1, int(np.ceil(pregrasp_distance / self.config.approach_step)))
        for distance in np.linspace(pregrasp_distance, 0.0, steps + 1):
            T = T_world_hand.copy()
            T[:3, 3] -= distance * approach
            hit = self.collision(T, opening)
            if hit is not None:
                return float(distance), *hit
        return None

