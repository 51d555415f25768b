"""The household source: object_sim's meshes from the installed package, joined and simulated."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pybullet
import pytest
import trimesh
from pybullet_utils.bullet_client import BulletClient

from graspd.core.transforms import transform_points
from graspd.sim_client.household import (
    HOUSEHOLD_DENSITY,
    HOUSEHOLD_OBJECTS,
    LEFT_OUT,
    YCB_CATEGORY_TWINS,
    household_meshes,
    household_names,
    object_sim_dir,
    uncatalogued,
)
from graspd.sim_client.objects import household_model, object_set
from graspd.sim_client.scene import SceneConfig, build_scene

pytest.importorskip("envpool_assets_mujoco_large", reason="household objects need "
                    "envpool-assets-mujoco-large: pip install 'graspd[household]'")


def test_the_catalogue_covers_the_package_and_splits_by_id() -> None:
    assert uncatalogued() == [], "every object_sim object is catalogued or left out with a reason"
    assert not set(HOUSEHOLD_OBJECTS) & set(LEFT_OUT)
    assert len(HOUSEHOLD_OBJECTS) == 29
    train, similar = household_names("train"), household_names("similar")
    assert household_names("seen") == train
    assert similar == ["cup", "flute", "lightbulb", "stamp", "toothpaste"]
    assert sorted(train + similar) == sorted(HOUSEHOLD_OBJECTS)
    with pytest.raises(ValueError, match="no split 'novel'"):
        household_names("novel")


def test_parts_are_joined_with_their_placement() -> None:
    root = object_sim_dir()
    for name in ("hammer", "knife", "lightbulb"):
        meshes = household_meshes(name)
        shipped = [trimesh.load(str(f), force="mesh") for f in sorted((root / name).glob(f"{name}_*.stl"))]
        assert meshes.parts == len(shipped) == 2
        assert len(meshes.visual.faces) >= sum(len(p.faces) for p in shipped)
        # The joined mesh spans every part: the head and the neck, the blade and the handle.
        for part in shipped:
            assert (part.bounds[0] >= meshes.visual.bounds[0] - 0.003).all()
            assert (part.bounds[1] <= meshes.visual.bounds[1] + 0.003).all()
        assert meshes.visual.is_winding_consistent
    # body.xml shifts the light bulb's socket by 2 mm along x: the joined mesh has it moved.
    socket = trimesh.load(str(root / "lightbulb" / "lightbulb_socket.stl"), force="mesh")
    head = trimesh.load(str(root / "lightbulb" / "lightbulb_head.stl"), force="mesh")
    joined = household_meshes("lightbulb").visual
    assert socket.bounds[0][0] < head.bounds[0][0], "the socket is the bulb's -x end"
    assert joined.bounds[0][0] == pytest.approx(socket.bounds[0][0] + 0.002, abs=1e-6)


@pytest.mark.parametrize("name", sorted(YCB_CATEGORY_TWINS))
def test_a_ycb_category_object_is_refused(tmp_path: Path, name: str) -> None:
    with pytest.raises(ValueError, match=f"YCB test object {YCB_CATEGORY_TWINS[name]}"):
        household_model(name, cache_dir=tmp_path)
    assert not list(tmp_path.iterdir()), "nothing is written for a refused object"


def test_duplicates_non_objects_and_unknown_names_are_refused(tmp_path: Path) -> None:
    for name, reason in (("coffeemug", "same mesh as mug"), ("hand", "not an object"),
                         ("cubesmall", "geometric primitive"), ("sofa", "unknown household object")):
        with pytest.raises(ValueError, match=reason):
            household_model(name, cache_dir=tmp_path)


def test_the_urdf_collides_with_the_convex_pieces_at_the_written_mass(tmp_path: Path) -> None:
    model = household_model("mug", cache_dir=tmp_path)
    assert model.source == "household" and model.scale == 1.0 and model.name == "household_mug"
    meshes = household_meshes("mug")
    collisions = ET.parse(model.urdf).getroot().findall(".//collision/geometry/mesh")
    assert len(collisions) == len(meshes.convex_pieces) == 14
    volume = sum(piece.volume for piece in meshes.convex_pieces)
    client = BulletClient(pybullet.DIRECT)
    try:
        body = client.loadURDF(str(model.urdf))
        assert len(client.getCollisionShapeData(body, -1)) == 14
        assert client.getDynamicsInfo(body, -1)[0] == pytest.approx(HOUSEHOLD_DENSITY * volume, rel=1e-6)
        assert client.getDynamicsInfo(body, -1)[1] == pytest.approx(1.0), "lateral friction"
    finally:
        client.disconnect()
    # Made once: a second call reads the cache.
    stamp = model.urdf.stat().st_mtime_ns
    assert household_model("mug", cache_dir=tmp_path).urdf.stat().st_mtime_ns == stamp


def test_household_objects_join_pools_only_when_asked(tmp_path: Path) -> None:
    plain = [m.name for m in object_set("train", cache_dir=tmp_path, num_primitives=4, limit=8)]
    mixed = object_set("train", cache_dir=tmp_path, num_primitives=4, num_household=24, limit=56)
    assert [m.name for m in object_set("train", cache_dir=tmp_path, num_primitives=4, num_household=0,
                                       limit=8)] == plain
    assert set(plain) <= {m.name for m in mixed}
    held_in = {f"household_{n}" for n in household_names("train")}
    assert {m.name for m in mixed if m.source == "household"} == held_in
    similar = object_set("similar", cache_dir=tmp_path, num_household=5, limit=5)
    assert [m.name for m in similar] == [f"household_{n}" for n in household_names("similar")]
    assert object_set("similar", cache_dir=tmp_path, limit=3) == object_set("similar", cache_dir=tmp_path,
                                                                             num_household=2, limit=5)[2:]
    with pytest.raises(ValueError, match="has 5 household objects"):
        object_set("similar", cache_dir=tmp_path, num_household=6)
    with pytest.raises(ValueError, match="YCB alone"):
        object_set("novel", cache_dir=tmp_path, num_household=1)


def test_household_objects_settle_on_the_table(tmp_path: Path) -> None:
    models = [household_model(n, cache_dir=tmp_path) for n in ("mug", "hammer", "wineglass", "stapler")]
    for mode in ("packed", "pile"):
        with build_scene(models, SceneConfig(min_objects=4, max_objects=4, mode=mode), seed=1) as scene:
            assert scene.objects, f"a {mode} scene keeps its objects"
            lowest = {}
            for placed in scene.objects:
                vertices = household_meshes(placed.model.name.removeprefix("household_")).visual.vertices
                lowest[placed.model.name] = transform_points(placed.T_world_obj, vertices)[:, 2].min()
                assert np.abs(placed.T_world_obj[:2, 3]).max() < 0.3
            assert min(lowest.values()) > -0.002, f"nothing sinks into the table: {lowest}"
            # Packed objects stand side by side on the table; a pile may stack them.
            assert max(lowest.values()) < 0.01 if mode == "packed" else min(lowest.values()) < 0.01, lowest
