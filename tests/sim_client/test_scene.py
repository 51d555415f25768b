"""Scenes (pybullet) and cameras: determinism, resting poses, link frames, rendering geometry, depth noise."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet
import pytest
import trimesh

from graspd.core.camera import REALSENSE_D435, depth_to_points
from graspd.core.transforms import look_at_poses, transform_points
from graspd.sim_client.objects import ObjectModel, object_set
from graspd.sim_client.rendering import (
    DepthNoise,
    apply_depth_noise,
    depth_edges,
    render_frame,
    sample_camera_poses,
)
from graspd.sim_client.scene import Scene, SceneConfig, build_scene

BOX_EXTENTS = np.array([0.05, 0.04, 0.03])  # m, the test box's mesh
REST_TOLERANCE = 0.005  # m: lowest mesh vertex of an object resting on the table


@pytest.fixture(scope="module")
def train_models(tmp_path_factory: pytest.TempPathFactory) -> list[ObjectModel]:
    return object_set("train", cache_dir=tmp_path_factory.mktemp("cache"), limit=16)


@pytest.fixture(scope="module")
def offset_box(tmp_path_factory: pytest.TempPathFactory) -> ObjectModel:
    """A box whose URDF has a rotated, shifted visual origin and a centre of mass off the link
    origin: T_world_obj is only right if both are handled."""
    folder = tmp_path_factory.mktemp("offset_box")
    mesh = folder / "box.obj"
    # Mesh units are centimetres, scaled by the URDF: the scale must be applied too.
    trimesh.creation.box(extents=BOX_EXTENTS * 100).export(mesh)
    origin = '<origin xyz="0.01 -0.02 0.015" rpy="0 0 0.4"/>'
    geometry = '<geometry><mesh filename="box.obj" scale="0.01 0.01 0.01"/></geometry>'
    (folder / "box.urdf").write_text(f"""<?xml version="1.0"?>
<robot name="offset_box"><link name="box">
  <contact><lateral_friction value="1.0"/></contact>
  <inertial><origin xyz="0.018 -0.012 0.02" rpy="0 0 0"/><mass value="0.1"/>
    <inertia ixx="2e-5" ixy="0" ixz="0" iyy="3e-5" iyz="0" izz="3.5e-5"/></inertial>
  <visual>{origin}{geometry}</visual>
  <collision>{origin}{geometry}</collision>
</link></robot>
""")
    return ObjectModel("offset_box", folder / "box.urdf", mesh, 0.01, "primitive")


def world_vertices(placed) -> np.ndarray:
    mesh = trimesh.load(placed.model.mesh, force="mesh", process=False)
    vertices = placed.model.scale * np.asarray(mesh.vertices)
    return transform_points(placed.T_world_obj, vertices)


def poses(scene: Scene) -> list[tuple[int, str, np.ndarray]]:
    return [(o.instance_id, o.model.name, o.T_world_obj) for o in scene.objects]


# -- scenes ------------------------------------------------------------------------------
@pytest.mark.parametrize(("kwargs", "field"), [
    ({"min_objects": 0}, "min_objects"), ({"min_objects": 5, "max_objects": 4}, "max_objects"),
    ({"mode": "heap"}, "mode"), ({"workspace_half_size": 0.5}, "workspace_half_size"),
    ({"drop_height": (0.3, 0.1)}, "drop_height"), ({"settle_max_steps": 0}, "settle_max_steps"),
])
def test_scene_config_validation_names_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=rf"SceneConfig\.{field}"):
        SceneConfig(**kwargs)


def test_build_scene_needs_models() -> None:
    with pytest.raises(ValueError, match="at least one"):
        build_scene([], SceneConfig())


def test_scene_is_deterministic_in_its_seed(train_models: list[ObjectModel]) -> None:
    config = SceneConfig(min_objects=3, max_objects=5, mode="pile")
    with build_scene(train_models, config, seed=11) as a, build_scene(train_models, config, seed=11) as b:
        pa, pb = poses(a), poses(b)
        assert a.seed == 11 and a.mode == "pile"
        assert [p[:2] for p in pa] == [p[:2] for p in pb]
        for (_, _, Ta), (_, _, Tb) in zip(pa, pb, strict=True):
            np.testing.assert_allclose(Ta, Tb, atol=1e-9)
    with build_scene(train_models, config, seed=12) as c:
        assert [p[1] for p in poses(c)] != [p[1] for p in pa] or not np.allclose(poses(c)[0][2], pa[0][2])


@pytest.mark.parametrize("mode", ["pile", "packed"])
def test_objects_rest_on_the_table_with_contiguous_ids(train_models: list[ObjectModel], mode: str) -> None:
    config = SceneConfig(min_objects=4, max_objects=6, mode=mode)
    with build_scene(train_models, config, seed=3) as scene:
        objects = scene.objects
        assert len(objects) >= 3
        assert [o.instance_id for o in objects] == list(range(1, len(objects) + 1))
        c = scene.client
        for o in objects:
            lowest = world_vertices(o)[:, 2].min()
            assert lowest > -REST_TOLERANCE, f"{o.model.name} sinks into the table"
            # In a pile an object may lie on others; it must then touch one of them.
            touches_other = any(p[2] != scene.table_id for p in c.getContactPoints(bodyA=o.body_id))
            assert abs(lowest) < REST_TOLERANCE or (mode == "pile" and touches_other), (o.model.name, lowest)
            assert np.linalg.norm(c.getBaseVelocity(o.body_id)[0]) < 0.02
            assert np.abs(o.T_world_obj[:2, 3]).max() < 0.3
        if mode == "packed":
            assert all(abs(world_vertices(o)[:, 2].min()) < REST_TOLERANCE for o in objects)


def test_pose_is_the_mesh_frame_not_the_centre_of_mass(offset_box: ObjectModel) -> None:
    with build_scene([offset_box], SceneConfig(min_objects=1, max_objects=1, mode="packed"), seed=0) as scene:
        (box,) = scene.objects
        z = world_vertices(box)[:, 2]
        # Flat on the table (the URDF keeps the box's z up): bottom at 0, top at its height.
        # pybullet's 1 mm convex-hull collision margin keeps it that far above the table.
        assert 0.0 <= z.min() < 0.002 and z.max() == pytest.approx(BOX_EXTENTS[2] + z.min(), abs=1e-4)
        # add_object / set_object_pose take the same frame that objects report.
        T = box.T_world_obj.copy()
        T[:3, 3] += [0.05, 0.0, 0.1]
        scene.set_object_pose(box.instance_id, T)
        np.testing.assert_allclose(scene.object(box.instance_id).T_world_obj, T, atol=1e-6)
        new_id = scene.add_object(offset_box, T)
        np.testing.assert_allclose(scene.object(new_id).T_world_obj, T, atol=1e-6)


def test_remove_object_and_fallen_objects(offset_box: ObjectModel) -> None:
    with build_scene([offset_box], SceneConfig(min_objects=3, max_objects=3, mode="packed"), seed=1) as scene:
        assert scene.instance_ids == [1, 2, 3]
        bodies = scene.client.getNumBodies()
        scene.remove_object(2)
        assert scene.instance_ids == [1, 3], "other ids stay as they are"
        assert scene.client.getNumBodies() == bodies - 1
        assert set(scene.body_to_instance().values()) == {1, 3}
        with pytest.raises(KeyError, match="instance id 2"):
            scene.remove_object(2)
        far = np.eye(4)
        far[:3, 3] = [0.5, 0.0, 0.2]
        off_table = scene.add_object(offset_box, far)
        assert off_table == 4
        assert scene.remove_fallen() == [4]
        scene.renumber()
        assert scene.instance_ids == [1, 2]
    with pytest.raises(pybullet.error):
        scene.client.getNumBodies()  # the context manager disconnected the client


def test_ycb_objects_rest_on_the_table(ycb: Path, tmp_path: Path) -> None:
    models = object_set("novel", cache_dir=tmp_path, ycb_dir=ycb)
    # The banana's URDF has a non-zero visual origin, the case that needs T_link_mesh.
    chosen = [m for m in models if m.name in ("011_banana", "010_potted_meat_can", "013_apple")] or models[:3]
    with build_scene(chosen, SceneConfig(min_objects=3, max_objects=3, mode="packed"), seed=0) as scene:
        assert len(scene.objects) == 3
        for o in scene.objects:
            # Visual mesh vs the V-HACD collision hulls pybullet uses: a few mm apart at most.
            assert abs(world_vertices(o)[:, 2].min()) < REST_TOLERANCE, o.model.name


# -- cameras and rendering ---------------------------------------------------------------
def test_sample_camera_poses_look_at_the_table() -> None:
    n = 8
    T = sample_camera_poses(n, np.random.default_rng(0))
    assert T.shape == (n, 4, 4) and T.dtype == np.float64
    R, eye = T[:, :3, :3], T[:, :3, 3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), (n, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    x, y, z = R[:, :, 0], R[:, :, 1], R[:, :, 2]
    np.testing.assert_allclose(x[:, 2], 0.0, atol=1e-12)  # level horizon
    assert (y[:, 2] < 0).all(), "image down points down the world"
    # Optical axis through a point near the table centre.
    s = -eye[:, 2] / z[:, 2]
    hit = eye + s[:, None] * z
    assert (np.abs(hit[:, :2]) <= 0.05 + 1e-9).all() and np.allclose(hit[:, 2], 0.0)
    distance = np.linalg.norm(eye - hit, axis=1)
    assert ((distance >= 0.55) & (distance <= 0.85)).all()
    elevation = np.rad2deg(np.arcsin(eye[:, 2] / distance))
    assert ((elevation >= 35) & (elevation <= 80)).all()
    azimuth = np.sort(np.arctan2(eye[:, 1] - hit[:, 1], eye[:, 0] - hit[:, 0]))
    gaps = np.diff(np.concatenate([azimuth, azimuth[:1] + 2 * np.pi]))
    assert gaps.max() < 2 * (2 * np.pi / n), "cameras spread around the table"


def box_surface_distance(points_box: np.ndarray) -> np.ndarray:
    q = np.abs(points_box) - BOX_EXTENTS / 2
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def test_back_projected_depth_lands_on_the_surfaces(offset_box: ObjectModel) -> None:
    with build_scene([offset_box], SceneConfig(min_objects=1, max_objects=1, mode="packed"), seed=2) as scene:
        (box,) = scene.objects
        for T_world_cam in sample_camera_poses(3, np.random.default_rng(5)):
            frame = render_frame(scene, REALSENSE_D435, T_world_cam)
            assert frame.depth.dtype == np.float32 and frame.depth.shape == (480, 640)
            assert frame.rgb.dtype == np.uint8 and frame.rgb.shape == (480, 640, 3)
            assert frame.instance.dtype == np.int32 and set(np.unique(frame.instance)) == {0, 1}
            points, index = depth_to_points(frame.depth, REALSENSE_D435)
            world = transform_points(T_world_cam, points.astype(np.float64))
            on_box = frame.instance.reshape(-1)[index] == 1
            assert on_box.sum() > 500
            # Table pixels all over the image lie on z = 0: depth is along z, not the ray.
            assert np.abs(world[~on_box, 2]).max() < 0.002
            local = (world[on_box] - box.T_world_obj[:3, 3]) @ box.T_world_obj[:3, :3]
            assert np.abs(box_surface_distance(local)).max() < 0.002
            top = np.abs(local[:, 2] - BOX_EXTENTS[2] / 2) < 0.001
            assert top.sum() > 100, "the top face is seen"
            np.testing.assert_allclose(world[on_box][top, 2], box.T_world_obj[2, 3] + BOX_EXTENTS[2] / 2,
                                       atol=0.002)


def test_rendered_pixels_align_with_the_pinhole_model(offset_box: ObjectModel) -> None:
    """The top face's pixels centre where K projects the face centre, to a quarter pixel;
    an off-by-one row or a half-pixel shift would fail."""
    with build_scene([offset_box], SceneConfig(min_objects=1, max_objects=1, mode="packed"), seed=4) as scene:
        (box,) = scene.objects
        top_centre = box.T_world_obj[:3, :3] @ [0, 0, BOX_EXTENTS[2] / 2] + box.T_world_obj[:3, 3]
        eye = top_centre + [0.0043, -0.0071, 0.45]  # above the face, off its centre
        T_world_cam = look_at_poses(eye, eye - [0.0, 0.0, 1.0])[0]
        frame = render_frame(scene, REALSENSE_D435, T_world_cam)
        v, u = np.nonzero(frame.instance == 1)
        centre_cam = (top_centre - eye) @ T_world_cam[:3, :3]
        expected = REALSENSE_D435.K @ centre_cam
        np.testing.assert_allclose([u.mean(), v.mean()], expected[:2] / expected[2], atol=0.25)


# -- depth noise -------------------------------------------------------------------------
def test_noise_grows_with_depth_and_is_quantised() -> None:
    rng = np.random.default_rng(0)
    noise = DepthNoise(edge_dropout=0.0)
    stds = []
    for z in (0.5, 1.5):
        depth = np.full((200, 200), z, dtype=np.float32)
        noisy = apply_depth_noise(depth, rng, noise)
        assert noisy.dtype == np.float32
        np.testing.assert_allclose(noisy * 1000, np.round(noisy * 1000), atol=1e-3)  # 1 mm steps
        sigma = noise.sigma_base + noise.sigma_quadratic * z**2
        expected = np.sqrt(sigma**2 + noise.quantisation**2 / 12)  # Gaussian + rounding
        stds.append(float((noisy - depth).std()))
        assert stds[-1] == pytest.approx(expected, rel=0.05)
        assert abs(float((noisy - depth).mean())) < 3 * expected / 200
    assert stds[1] > 3 * stds[0]


def test_edge_dropout_and_identity_when_disabled() -> None:
    depth = np.full((100, 100), 0.8, dtype=np.float32)
    depth[:, 50:] = 0.6  # a step: columns 49 and 50 are edges
    depth[0, :10] = 0.0  # no return stays no return
    edges = depth_edges(depth, 0.01)
    assert edges[:, [49, 50]].all() and edges.sum() == 200
    noisy = apply_depth_noise(depth, np.random.default_rng(1), DepthNoise(edge_dropout=0.5))
    dropped = noisy[edges] == 0
    assert 0.35 < dropped.mean() < 0.65
    assert (noisy[~edges & (depth > 0)] > 0).all() and (noisy[0, :10] == 0).all()
    again = apply_depth_noise(depth, np.random.default_rng(1), DepthNoise(edge_dropout=0.5))
    np.testing.assert_array_equal(noisy, again)
    off = apply_depth_noise(depth, np.random.default_rng(1), DepthNoise(enabled=False))
    assert off is not depth
    np.testing.assert_array_equal(off, depth)
    with pytest.raises(ValueError, match="edge_dropout"):
        DepthNoise(edge_dropout=1.5)
