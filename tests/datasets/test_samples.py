"""Training samples: label remapping into camera bins, the GraspNet-1Billion layout loader, and
samples without grasp labels (the segmenter's) drawing the same points."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from graspd.core.discretisation import bin_rotations
from graspd.core.grasp_set import quaternion_xyzw_to_rotation
from graspd.core.transforms import transform_points
from graspd.datasets.dataset_format import FreeCells, load_collisions, save_collision
from graspd.datasets.samples import (
    VIEW_MAX_MU,
    GraspNetDataset,
    SampleConfig,
    SceneDataset,
    collate,
    good_grasp_counts,
)
from graspd.labels.force_closure import MU_LABEL
from graspd.labels.grasp_labels import bin_remap, remap_labels

from .graspnet_fixture import make_graspnet_root


def test_bin_remap_identity() -> None:
    views, angles = bin_remap(np.eye(3))
    np.testing.assert_array_equal(views, np.arange(300))
    np.testing.assert_array_equal(angles, np.tile(np.arange(12), (300, 1)))


@pytest.mark.parametrize("mirror", [False, True])
def test_bin_remap_matches_rotated_grasps(mirror: bool) -> None:
    R = quaternion_xyzw_to_rotation(np.array([[0.3, -0.2, 0.5, 0.8]]))[0].astype(np.float64)
    if mirror:
        R = np.diag([-1.0, 1, 1]) @ R
    views, angles = bin_remap(R)
    rot = bin_rotations().astype(np.float64)
    obj = np.einsum("ij,vajk->vaik", R, rot[views[:, None], angles])  # object bins moved to camera
    approach_err = np.degrees(np.arccos(np.clip((obj[..., 0] * rot[..., 0]).sum(-1), -1, 1)))
    closing_err = np.degrees(np.arccos(np.clip(np.abs((obj[..., 1] * rot[..., 1]).sum(-1)), -1, 1)))
    assert approach_err.max() < 9.0  # half the spacing of 300 views, about 11.7 degrees apart
    assert closing_err.max() < 7.5 + 9.0  # half an angle bin plus the approach error
    labels = np.arange(2 * 300 * 12 * 4).reshape(2, 300, 12, 4)
    moved = remap_labels(labels, views, angles)
    assert moved[1, 5, 3, 2] == labels[1, views[5], angles[5, 3], 2]


@pytest.fixture(scope="module")
def graspnet_root(tmp_path_factory):
    return make_graspnet_root(tmp_path_factory.mktemp("graspnet"))


def test_graspnet_layout_loader_reads_its_fixture(graspnet_root) -> None:
    root, anns, T_objs, T_table_cam = graspnet_root
    ds = GraspNetDataset(root, scenes=[0], config=SampleConfig(num_points=4000))
    assert len(ds) == 1
    s = ds[0]
    assert s["points"].shape == (4000, 3) and s["points"].dtype == np.float32
    assert 0.2 < s["objectness"].mean() < 0.95  # objects and some table around them
    assert (s["label_index"][s["objectness"] == 1] >= 0).all()
    assert s["graspness"].min() >= 0 and s["graspness"].max() == pytest.approx(1.0)
    # Label rows are the referenced annotation points moved into the camera frame, in order.
    T_cam_table = np.linalg.inv(T_table_cam)
    expected = np.concatenate([transform_points(T_cam_table @ T, a.points)
                               for a, T in zip(anns, T_objs, strict=True)])
    gaps = np.linalg.norm(s["label_points"][:, None] - expected[None], axis=2)
    rows = gaps.argmin(axis=1)
    np.testing.assert_allclose(gaps.min(axis=1), 0.0, atol=1e-5)
    assert (np.diff(rows) > 0).all()
    assert set(np.unique(s["label_index"][s["label_index"] >= 0])) == set(range(len(rows)))
    # Friction codes: self and scene collisions (the fixture's angle bin 0) removed, then remapped.
    R = (T_cam_table @ T_objs[0])[:3, :3]
    obj_codes = np.where(anns[0].collision, 0, anns[0].mu_code)
    obj_codes[:, :, 0] = 0
    first = rows < 25
    assert first.any()
    np.testing.assert_array_equal(s["label_mu"][first], remap_labels(obj_codes, *bin_remap(R))[rows[first]])
    code_max = MU_LABEL.index(VIEW_MAX_MU) + 1
    good = ((s["label_mu"] > 0) & (s["label_mu"] <= code_max)).sum(axis=(2, 3))
    assert good.any() and np.array_equal(s["label_good"], good)
    # Each point's label is on its own object: the nearest label point is close to it.
    on = s["label_index"] >= 0
    gap = np.linalg.norm(s["points"][on] - s["label_points"][s["label_index"][on]], axis=1)
    assert np.median(gap) < 0.03


def test_collate_offsets_label_rows(graspnet_root) -> None:
    root = graspnet_root[0]
    ds = GraspNetDataset(root, scenes=[0], config=SampleConfig(num_points=1000, augment=True))
    a = ds[0]
    ds.set_epoch(1)
    b = ds[0]
    assert not np.allclose(a["points"], b["points"])  # new sample and augmentation per epoch
    batch = collate([a, b])
    assert batch["points"].shape == (2, 1000, 3)
    na, nb = len(a["label_points"]), len(b["label_points"])
    assert len(batch["label_points"]) == na + nb and batch["label_mu"].shape == (na + nb, 300, 12, 4)
    idx = batch["label_index"][1]
    assert (idx[idx >= 0] >= na).all()
    own = b["label_index"][b["label_index"] >= 0]
    np.testing.assert_array_equal(batch["label_mu"][idx[idx >= 0]], b["label_mu"][own])
    assert (batch["label_batch"][:na] == 0).all() and (batch["label_batch"][na:] == 1).all()


@pytest.mark.parametrize("shape", [(5, 300, 12, 4), (4, 3, 5)])  # rows of 14400 bits; of 15 bits
def test_collision_masks_round_trip_and_unpack_by_row(tmp_path: Path, shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(0)
    masks = {3: rng.random(shape) < 0.3, 7: np.zeros(shape, dtype=bool)}
    save_collision(tmp_path / "collision.npz", masks)
    loaded = load_collisions(tmp_path / "collision.npz")
    assert sorted(loaded) == [3, 7]
    for inst, mask in masks.items():
        assert np.array_equal(loaded[inst][:], mask)
        rows = np.array([2, 0, 2])
        got = loaded[inst][rows]
        assert got.dtype == bool and np.array_equal(got, mask[rows])


@pytest.mark.parametrize("shape", [(6, 300, 12, 4), (5, 3, 5)])  # rows of 14400 bits; of 15 bits
def test_free_cells_mask_the_rows_they_are_asked_for(tmp_path: Path, shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(1)
    mask = rng.random(shape) < 0.98  # mostly blocked, as scene collisions are
    save_collision(tmp_path / "collision.npz", {1: mask})
    free = FreeCells.from_packed(load_collisions(tmp_path / "collision.npz")[1])
    assert len(free.flat) == (~mask).sum()
    values = rng.integers(1, 255, size=shape, dtype=np.uint8)
    # no rows: an object with no sampled point in the frame (hidden behind others)
    for rows in (np.array([0, 3, 4]), np.array([2]), np.arange(shape[0]), slice(None),
                 np.array([], dtype=np.int64)):
        expected = np.where(mask[rows], 0, values[rows])
        np.testing.assert_array_equal(free.keep_free(values[rows], rows), expected)
    with pytest.raises(ValueError, match="unique rows"):
        free.keep_free(values[[1, 1]], np.array([1, 1]))


def test_good_grasp_counts_count_codes_up_to_the_view_limit() -> None:
    rng = np.random.default_rng(2)
    codes = (rng.random((7, 300, 12, 4)) < 0.05) * rng.integers(1, len(MU_LABEL) + 1, size=(7, 300, 12, 4))
    codes = codes.astype(np.uint8)
    code_max = MU_LABEL.index(VIEW_MAX_MU) + 1
    expected = ((codes > 0) & (codes <= code_max)).sum(axis=(2, 3))
    got = good_grasp_counts(codes)
    assert got.dtype == np.uint8 and expected.any() and np.array_equal(got, expected)
    assert good_grasp_counts(codes[:0]).shape == (0, 300)
    with pytest.raises(ValueError, match="uint8"):
        good_grasp_counts(codes.astype(np.int64))


def test_batches_built_on_threads_equal_one_by_one(tiny_dataset) -> None:
    dataset = SceneDataset(tiny_dataset, SampleConfig(num_points=2048, augment=True), seed=5)
    dataset.set_epoch(1)
    serial = [dataset[i] for i in range(len(dataset))]
    dataset.load_threads = 2
    for _ in range(2):  # the second pass reads the cached scene collisions
        threaded = dataset.__getitems__(list(range(len(dataset))))
        for a, b in zip(serial, threaded, strict=True):
            assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_samples_without_grasp_labels_are_the_same_draws(tiny_dataset) -> None:
    config = SampleConfig(num_points=2048, augment=True)
    light = SceneDataset(tiny_dataset, dataclasses.replace(config, grasp_labels=False), seed=3)
    full = SceneDataset(tiny_dataset, config, seed=3)
    for dataset in (light, full):
        dataset.set_epoch(2)
    for index in range(len(full)):
        a, b = light[index], full[index]
        assert set(a) == {"points", "instance"} and a["instance"].dtype == np.int64
        np.testing.assert_array_equal(a["points"], b["points"])
        labelled = b["instance"] > 0  # SceneDataset zeroes object points without a label point
        np.testing.assert_array_equal(a["instance"][labelled], b["instance"][labelled])
        assert (a["instance"] > 0).sum() >= labelled.sum() > 0


def test_scenes_takes_the_first_complete_scenes_or_says_which_is_missing(tiny_dataset, tmp_path) -> None:
    root = tmp_path / "growing"
    shutil.copytree(tiny_dataset, root)
    info = json.loads((root / "dataset.json").read_text())
    (root / "dataset.json").write_text(json.dumps({**info, "num_scenes": 2}))  # scene 1 not made yet
    everything, first = SceneDataset(root), SceneDataset(root, scenes=1)
    assert everything.frames == first.frames == [(0, 0), (0, 1)]
    with pytest.raises(ValueError, match="scene 1 of the first 2 is not complete"):
        SceneDataset(root, scenes=2)
    with pytest.raises(ValueError, match=r"scenes must be in \[1, 2\]"):
        SceneDataset(root, scenes=3)
