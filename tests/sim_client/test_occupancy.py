"""The shadow model: what one depth image cannot see behind its surfaces counts as occupied."""

from __future__ import annotations

import numpy as np
import pytest

from graspd.core.camera import CameraIntrinsics
from graspd.sim_client.hand_collision import HandCollisionChecker
from graspd.sim_client.occupancy import TABLE_CLEARANCE, DepthView, ShadowConfig, shadow_voxels

INTRINSICS = CameraIntrinsics(width=160, height=120, fx=150.0, fy=150.0, cx=80.0, cy=60.0)


def looking_down(height: float) -> np.ndarray:
    """T_world_cam of a camera ``height`` m over the origin, looking straight down (OpenCV axes)."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[2, 3] = height
    return T


def box_on_table(height: float = 0.5, top: float = 0.1, half: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """Depth of the table (z = 0) with a box's top face at ``top`` over |x|, |y| < half; and the
    world points of that face."""
    v, u = np.mgrid[0:INTRINSICS.height, 0:INTRINSICS.width]
    x = (u - INTRINSICS.cx) / INTRINSICS.fx
    y = (v - INTRINSICS.cy) / INTRINSICS.fy
    depth = np.full(u.shape, height, dtype=np.float32)
    on_box = (np.abs(x * (height - top)) < half) & (np.abs(y * (height - top)) < half)
    depth[on_box] = height - top
    points = np.stack([x[on_box] * (height - top), -y[on_box] * (height - top),
                       np.full(on_box.sum(), top)], axis=1)
    return depth, points


def test_the_space_behind_an_observed_surface_is_occupied_and_in_front_of_it_free():
    depth, face = box_on_table()
    config = ShadowConfig(shadow_depth=0.04, surface_margin=0.006, voxel_size=0.005)
    voxels = shadow_voxels([DepthView(depth, INTRINSICS, looking_down(0.5))], face, config)
    assert len(voxels)
    # Only the box's shadow, the cone of rays through its face (it widens below it), nothing
    # over the open table around it.
    cone = 0.03 * (0.5 - voxels[:, 2]) / (0.5 - 0.1)
    assert (np.abs(voxels[:, :2]).max(axis=1) < cone + 0.005).all()
    heights = voxels[:, 2]
    assert heights.max() < 0.1 - 0.006 + 1e-9  # in front of and on the surface: free
    assert heights.min() >= 0.1 - 0.04 - 0.005  # bounded depth
    # a voxel 2 cm under the box's face, in the middle, is occupied
    assert (np.linalg.norm(voxels - [0.0, 0.0, 0.08], axis=1) < 0.005).any()


def test_the_table_is_the_tables_and_pixels_without_a_return_say_nothing():
    depth, face = box_on_table(top=0.02)
    view = DepthView(depth, INTRINSICS, looking_down(0.5))
    voxels = shadow_voxels([view], face, ShadowConfig(shadow_depth=0.05))
    assert (voxels[:, 2] >= TABLE_CLEARANCE).all()
    assert len(shadow_voxels([DepthView(np.zeros_like(depth), INTRINSICS, looking_down(0.5))], face)) == 0


def test_the_planning_scene_refuses_a_hand_in_the_shadow_and_passes_it_in_front():
    depth, face = box_on_table()
    voxels = shadow_voxels([DepthView(depth, INTRINSICS, looking_down(0.5))], face)
    checker = HandCollisionChecker(np.zeros((0, 3)), unseen_world=voxels, unseen_voxel_size=0.005)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # hand z (approach) down
    T[:3, 3] = [0.0, 0.0, 0.08 + 0.105]  # pads 2 cm under the box's top face
    assert checker.collision(T, 0.02)[1] == "unseen"  # fingers 1 cm off its middle: in its shadow
    assert checker.collision(T, 0.08) is None  # fingers 4 cm off it: beside the 6 cm box, seen free
    T[2, 3] = 0.25 + 0.105  # high above it
    assert checker.collision(T, 0.02) is None


Corner = tuple[float, float, float]


def cast_depth(T_world_cam: np.ndarray, boxes: list[tuple[Corner, Corner]]) -> np.ndarray:
    """The depth image (camera z, 0 = no return) of axis-aligned world boxes (lo, hi corners)."""
    v, u = np.mgrid[0:INTRINSICS.height, 0:INTRINSICS.width]
    rays = np.stack([(u - INTRINSICS.cx) / INTRINSICS.fx, (v - INTRINSICS.cy) / INTRINSICS.fy,
                     np.ones(u.shape)], axis=-1).reshape(-1, 3) @ T_world_cam[:3, :3].T
    origin = T_world_cam[:3, 3]
    nearest = np.full(len(rays), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for lo, hi in boxes:  # slabs: t where the ray is inside every pair of planes
            t1, t2 = (np.asarray(lo) - origin) / rays, (np.asarray(hi) - origin) / rays
            enter = np.nanmax(np.minimum(t1, t2), axis=1)
            leave = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (enter <= leave) & (enter > 0)
            nearest[hit] = np.minimum(nearest[hit], enter[hit])
    return np.where(np.isfinite(nearest), nearest, 0.0).reshape(u.shape).astype(np.float32)


def test_a_second_view_that_sees_through_a_shadow_frees_it():
    """A 1 cm plate 9-10 cm over the table: the camera above shadows the free space under it;
    a camera from the side, whose rays pass under the plate to a wall, frees that space and
    leaves the plate's own inside occupied."""
    plate = ((-0.03, -0.03, 0.09), (0.03, 0.03, 0.10))
    wall = ((0.3, -1.0, 0.0), (0.32, 1.0, 1.0))
    table = ((-1.0, -1.0, -0.1), (1.0, 1.0, 0.0))
    above = looking_down(0.5)
    side = np.eye(4)
    side[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # looking along +x
    side[:3, 3] = [-0.4, 0.0, 0.075]
    views = [DepthView(cast_depth(T, [plate, wall, table]), INTRINSICS, T) for T in (above, side)]
    _, face = box_on_table(top=0.1)  # the plate's top face as the camera above sees it
    config = ShadowConfig(shadow_depth=0.04, surface_margin=0.006, voxel_size=0.005)

    def occupied(voxels: np.ndarray, point: tuple[float, float, float]) -> bool:
        return bool((np.abs(voxels - point).max(axis=1) <= 0.0025 + 1e-9).any())

    one, two = shadow_voxels(views[:1], face, config), shadow_voxels(views, face, config)
    assert occupied(one, (0.0025, 0.0025, 0.0725)) and not occupied(two, (0.0025, 0.0025, 0.0725))  # under it
    assert occupied(one, (0.0025, 0.0025, 0.0925)) and occupied(two, (0.0025, 0.0025, 0.0925))  # inside it
    assert len(two) < len(one)
    assert len(shadow_voxels([views[0], views[0]], face, config)) == len(one)  # the same view twice: no news


@pytest.mark.parametrize("field", ["shadow_depth", "surface_margin", "voxel_size"])
def test_config_refuses_a_non_positive_length(field):
    with pytest.raises(ValueError, match=field):
        ShadowConfig(**{field: 0.0})
