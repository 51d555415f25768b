from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pybullet
import pytest
import trimesh
from pybullet_utils.bullet_client import BulletClient

from graspd.sim_client.clutter_removal import object_class
from graspd.sim_client.objects import (
    LARGE_KINDS,
    LARGE_SCENE_POOL,
    PRIMITIVE_DENSITY,
    PRIMITIVE_KINDS,
    SHAPED_KINDS,
    SMALL_PART_KINDS,
    ObjectModel,
    _large_mesh,
    _shaped_mesh,
    large_model,
    object_set,
    primitive_model,
    random_urdf_ids,
    shaped_model,
)


def test_splits_are_disjoint_and_fixed(tmp_path: Path) -> None:
    train = object_set("train", cache_dir=tmp_path, num_primitives=3)
    seen = object_set("seen", cache_dir=tmp_path, num_primitives=3)
    similar = object_set("similar", cache_dir=tmp_path)
    assert [m.name for m in train] == [m.name for m in seen], "train and seen share one object pool"
    assert len(train) == 900 + 3 and len(similar) == 100
    assert len({m.name for m in train}) == len(train), "names are unique"
    assert not {m.name for m in train} & {m.name for m in similar}
    assert {m.source for m in similar} == {"random_urdfs"}
    assert all(int(m.name[-3:]) % 10 == 9 for m in similar)
    assert all(int(m.name[-3:]) % 10 != 9 for m in train if m.source == "random_urdfs")
    assert set(random_urdf_ids("train")).isdisjoint(random_urdf_ids("similar"))


def test_random_urdf_models_read_their_urdf(tmp_path: Path) -> None:
    for model in object_set("similar", cache_dir=tmp_path, limit=3):
        assert model.urdf.is_file() and model.mesh.is_file() and model.mesh.suffix == ".obj"
        assert model.scale == pytest.approx(0.015)
        np.testing.assert_array_equal(model.T_link_mesh, np.eye(4))
    assert object_set("similar", cache_dir=tmp_path, limit=1)[0].name == "random_urdf_009"


def test_limit_keeps_both_sources_in_a_fixed_order(tmp_path: Path) -> None:
    small = object_set("train", cache_dir=tmp_path, limit=6)
    assert [m.source for m in small] == ["random_urdfs", "primitive"] * 3
    # Only the primitives that the limit keeps are generated.
    assert len(list(tmp_path.rglob("*.urdf"))) == 3
    assert [m.name for m in small] == [m.name for m in object_set("train", cache_dir=tmp_path)[:6]]
    assert object_set("train", cache_dir=tmp_path, limit=0) == []


def test_shaped_objects_extend_the_pool_without_changing_it(tmp_path: Path) -> None:
    plain = [m.name for m in object_set("train", cache_dir=tmp_path, num_primitives=4, limit=8)]
    mixed = object_set("train", cache_dir=tmp_path, num_primitives=4, num_shaped=4, limit=16)
    # The generated half alternates primitive and shaped, so the pool of 2n holds the n before.
    assert set(plain) <= {m.name for m in mixed}
    assert [m.name.split("_")[0] for m in mixed[1:8:2]] == ["prim", "shaped", "prim", "shaped"]
    assert sum(m.name.startswith("shaped_") for m in mixed) == 4
    with pytest.raises(ValueError, match="num_shaped"):
        object_set("train", cache_dir=tmp_path, num_shaped=-1)


def made_twice(make, kinds: tuple[str, ...], tmp_path: Path, seed: int) -> list[ObjectModel]:
    """Two of each kind from ``make`` (index, cache_dir, seed), checked to come out byte for byte
    the same from a second, empty cache."""
    n = 2 * len(kinds)
    models = [make(i, cache_dir=tmp_path / "a", seed=seed) for i in range(n)]
    again = [make(i, cache_dir=tmp_path / "b", seed=seed) for i in range(n)]
    assert {m.name.split("_")[1] for m in models} == set(kinds)
    assert all(a.mesh.read_bytes() == b.mesh.read_bytes() for a, b in zip(models, again, strict=True))
    return models


def test_shaped_objects_are_deterministic_watertight_and_physical(tmp_path: Path) -> None:
    models = made_twice(shaped_model, SHAPED_KINDS, tmp_path, seed=3)
    # Their random stream is their own, not the primitives' of the same (seed, index).
    on_primitive_stream = _shaped_mesh("bottle", np.random.default_rng([3, 0]))
    assert trimesh.load(models[0].mesh, force="mesh").volume != pytest.approx(on_primitive_stream.volume)
    client = BulletClient(pybullet.DIRECT)
    try:
        for model in models:
            mesh = trimesh.load(model.mesh, force="mesh")
            assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0, model.name
            np.testing.assert_allclose(mesh.center_mass, 0.0, atol=1e-6)
            assert mesh.extents.max() <= 0.23 and np.sort(mesh.extents)[1] <= 0.16, (model.name, mesh.extents)
            mass = float(ET.parse(model.urdf).getroot().find("link/inertial/mass").get("value"))
            assert mass == pytest.approx(PRIMITIVE_DENSITY * mesh.volume, rel=1e-4)
            body = client.loadURDF(str(model.urdf))
            assert client.getDynamicsInfo(body, -1)[0] == pytest.approx(mass, rel=1e-6)
        kinds = {m.name.split("_")[1]: trimesh.load(m.mesh, force="mesh") for m in models}
        # The thin parts that make small-scale grasps: ring tubes under 2 cm, open-top rims.
        assert kinds["ring"].extents[2] < 0.02
        assert kinds["cup"].volume < 0.5 * kinds["cup"].convex_hull.volume
    finally:
        client.disconnect()


def test_unknown_split_and_bad_arguments(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown split 'test'"):
        object_set("test", cache_dir=tmp_path)
    with pytest.raises(ValueError, match="limit"):
        object_set("train", cache_dir=tmp_path, limit=-1)
    with pytest.raises(ValueError, match="source"):
        ObjectModel("x", tmp_path / "x.urdf", tmp_path / "x.obj", 1.0, "shapenet")


def test_novel_names_the_missing_directory(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="ycb_dir is None"):
        object_set("novel", cache_dir=tmp_path)
    missing = tmp_path / "no_ycb_here"
    with pytest.raises(FileNotFoundError, match=re.escape(str(missing))):
        object_set("novel", cache_dir=tmp_path, ycb_dir=missing)


def test_novel_is_ycb(ycb: Path, tmp_path: Path) -> None:
    models = object_set("novel", cache_dir=tmp_path, ycb_dir=ycb)
    assert models, "the YCB folder holds objects"
    assert [m.name for m in models] == sorted(m.name for m in models)
    for model in models:
        assert model.source == "ycb" and model.scale == 1.0
        assert model.mesh == (ycb / model.name / "google_16k" / "textured.obj").resolve()
    banana = [m for m in models if m.name == "011_banana"]
    if banana:  # its URDF shifts the mesh: the visual origin must be kept
        assert np.linalg.norm(banana[0].T_link_mesh[:3, 3]) > 0.01
    assert len(object_set("novel", cache_dir=tmp_path, ycb_dir=ycb, limit=2)) == min(2, len(models))


def test_primitives_are_deterministic_and_cached(tmp_path: Path) -> None:
    n = 2 * len(PRIMITIVE_KINDS)
    a = [primitive_model(i, cache_dir=tmp_path / "a", seed=3) for i in range(n)]
    b = [primitive_model(i, cache_dir=tmp_path / "b", seed=3) for i in range(n)]
    c = [primitive_model(i, cache_dir=tmp_path / "c", seed=4) for i in range(n)]
    assert a[7].name == "prim_box_0007" and [m.name for m in a] == [m.name for m in b]
    for x, y in zip(a, b, strict=True):
        assert x.mesh.read_bytes() == y.mesh.read_bytes() and x.urdf.read_bytes() == y.urdf.read_bytes()
    assert sum(x.mesh.read_bytes() != z.mesh.read_bytes() for x, z in zip(a, c, strict=True)) == n
    # Present files are reused, not rewritten.
    stamp = a[0].urdf.stat().st_mtime_ns
    again = primitive_model(0, cache_dir=tmp_path / "a", seed=3)
    assert again == a[0] and again.urdf.stat().st_mtime_ns == stamp


def test_primitives_are_table_top_sized_and_physical(tmp_path: Path) -> None:
    models = [primitive_model(i, cache_dir=tmp_path, seed=0) for i in range(4 * len(PRIMITIVE_KINDS))]
    assert {m.name.split("_")[1] for m in models} == set(PRIMITIVE_KINDS)
    client = BulletClient(pybullet.DIRECT)
    try:
        small_width = 0
        for model in models:
            assert model.source == "primitive" and model.scale == 1.0
            mesh = trimesh.load(model.mesh, force="mesh")
            assert mesh.is_watertight
            extents = mesh.extents
            assert extents.min() >= 0.01 - 1e-6 and extents.max() <= 0.12 + 1e-6, (model.name, extents)
            kind = model.name.split("_")[1]
            if kind in SMALL_PART_KINDS:
                assert extents.max() <= 0.12 and np.sort(extents)[1] <= 0.03 + 1e-6, (model.name, extents)
            small_width += np.sort(extents)[0] < 0.04
            link = ET.parse(model.urdf).getroot().find("link")
            assert float(link.find("contact/lateral_friction").get("value")) == 1.0
            mass = float(link.find("inertial/mass").get("value"))
            assert mass == pytest.approx(PRIMITIVE_DENSITY * mesh.volume, rel=1e-4)  # OBJ keeps 8 decimals
            body = client.loadURDF(str(model.urdf))
            assert client.getDynamicsInfo(body, -1)[0] == pytest.approx(mass, rel=1e-6)
        # Grasps narrower than 4 cm are well represented: most primitives have such a side.
        assert small_width >= len(models) // 2
    finally:
        client.disconnect()


def test_large_objects_are_tall_heavy_and_graspable_across_one_side(tmp_path: Path) -> None:
    models = made_twice(large_model, LARGE_KINDS, tmp_path, seed=1)
    for model in models:
        mesh = trimesh.load(model.mesh, force="mesh")
        assert mesh.is_watertight and mesh.volume > 0, model.name
        np.testing.assert_allclose(mesh.center_mass, 0.0, atol=1e-6)
        extents = np.sort(mesh.extents)
        # tall, and one side within the Panda's 8 cm stroke
        assert 0.08 <= extents[2] <= 0.25 and extents[0] < 0.08, (model.name, extents)
        mass = float(ET.parse(model.urdf).getroot().find("link/inertial/mass").get("value"))
        assert 0.1 <= mass <= 1.5, (model.name, mass)
    assert object_class(models[0]) == "medium_large"
    with pytest.raises(ValueError, match="large kind"):
        _large_mesh("jug", np.random.default_rng(0))


def test_large_objects_join_a_training_pool_after_the_scene_kinds_own(tmp_path: Path) -> None:
    pool = object_set("train", cache_dir=tmp_path, num_primitives=4, num_large=3, limit=64)
    large = [m.name for m in pool if m.name.startswith("large_")]
    first = LARGE_SCENE_POOL  # grasp-sim's large scenes hold objects 0 .. LARGE_SCENE_POOL - 1
    assert large == [f"large_{LARGE_KINDS[i % 3]}_{i:04d}" for i in range(first, first + 3)]
    others = {m.name for m in object_set("train", cache_dir=tmp_path, num_primitives=4, limit=64)}
    assert {m.name for m in pool} - set(large) <= others  # the rest of the pool as without them
    with pytest.raises(ValueError, match="num_large"):
        object_set("train", cache_dir=tmp_path, num_large=-1)
