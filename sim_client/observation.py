"""What a planner sees of a scene: one noisy depth image from a D435-like camera, its pose and
the workspace box, the same for every planner.

The camera pose is drawn once per round from the round's seed (a camera fixed in the cell;
``fixed_cameras`` adds a second opposite it); each attempt re-renders the scene as it is
then, with fresh sensor noise seeded by (round seed, attempt), so a seed gives the same
observations for every planner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graspd.core.camera import REALSENSE_D435, CameraIntrinsics, depth_to_points
from graspd.core.transforms import transform_points
from graspd.core.workspace import camera_box_around, inside_box
from graspd.sim_client.rendering import (
    DepthNoise,
    RenderedFrame,
    apply_depth_noise,
    render_frame,
    sample_camera_poses,
)
from graspd.sim_client.scene import Scene

# A box of this half-size (m) around the table centre holds the pile (objects are dropped
# within 0.15 m of it) and some table around it, which the collision checks need.
WORKSPACE_HALF_SIZE = 0.2
CAMERA_DISTANCE = (0.55, 0.75)  # m from the table centre
# Steep views, as a camera mounted over a bin or table looks: the pile's top faces are
# seen, where a robot approaches from above.
CAMERA_ELEVATION_DEG = (55.0, 80.0)
DEPTH_NOISE = DepthNoise()  # graspd's D435-like model, on


@dataclass(frozen=True, eq=False)
class Observation:
    """One view of the scene, as a planner gets it.

    depth: (H, W) float32 metres along the camera z axis, 0 = no return (noisy);
    T_world_cam: (4, 4) world <- camera, OpenCV convention; workspace: (2, 3) camera-frame
    box (the request's workspace); label: a name for logs and request ids.
    """

    depth: np.ndarray
    intrinsics: CameraIntrinsics
    T_world_cam: np.ndarray
    workspace: np.ndarray
    label: str

    def points_camera(self) -> np.ndarray:
        """(N, 3) float32 camera-frame points of the depth image inside the workspace: what
        the server keeps of the request."""
        points = depth_to_points(self.depth, self.intrinsics)[0]
        return points[inside_box(points, self.workspace)]

    def points_world(self) -> np.ndarray:
        """(N, 3) float64 world-frame points of the depth image inside the workspace."""
        points = self.points_camera().astype(np.float64)
        return transform_points(self.T_world_cam, points)


def fixed_camera(rng: np.random.Generator) -> np.ndarray:
    """(4, 4) T_world_cam of a camera looking down at the table centre from a random side."""
    return sample_camera_poses(1, rng, distance=CAMERA_DISTANCE, elevation_deg=CAMERA_ELEVATION_DEG)[0]


def fixed_cameras(rng: np.random.Generator, count: int) -> list[np.ndarray]:
    """``count`` (1 or 2) T_world_cam of a cell's cameras: ``fixed_camera``'s, and the second
    opposite it (turned 180 degrees about the vertical through the table centre), which sees
    the sides the first cannot."""
    if count not in (1, 2):
        raise ValueError(f"a cell has 1 or 2 cameras, got {count!r}")
    first = fixed_camera(rng)
    opposite = np.diag([-1.0, -1.0, 1.0, 1.0])  # Rz(180 degrees)
    return [first, opposite @ first][:count]


def observe(scene: Scene, T_world_cam: np.ndarray, rng: np.random.Generator, label: str,
            noise: DepthNoise = DEPTH_NOISE, intrinsics: CameraIntrinsics = REALSENSE_D435,
            workspace_half_size: float = WORKSPACE_HALF_SIZE) -> tuple[Observation, RenderedFrame]:
    """Render ``scene`` and corrupt its depth; returns the planner's observation and the clean
    frame (with its instance mask, which only the simulator's bookkeeping may read)."""
    frame = render_frame(scene, intrinsics, T_world_cam)
    depth = apply_depth_noise(frame.depth, rng, noise)
    workspace = camera_box_around(frame.T_world_cam, np.zeros(3), workspace_half_size)
    return Observation(depth, intrinsics, frame.T_world_cam, workspace, label), frame
