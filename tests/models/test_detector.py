"""The detector pipeline end to end on a rendered frame, from a checkpoint file."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from graspd.core.camera import depth_to_points
from graspd.datasets.dataset_format import FrameRecord, frame_path
from graspd.models.checkpoint_io import CheckpointError, save_checkpoint
from graspd.models.detector import DetectOptions, GraspDetector
from graspd.models.network import GraspNetwork

from ..conftest import tiny_model_config

SMALL = tiny_model_config("small", num_seeds=64)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "small.pt"
    save_checkpoint(path, "grasp", SMALL.to_dict(), GraspNetwork(SMALL).state_dict(), {"note": "untrained"},
                    half=True)
    return path


def frame_cloud(root) -> np.ndarray:
    record = FrameRecord.load(frame_path(root, 0, 0))
    return depth_to_points(record.depth_m, record.intrinsics)[0]


def test_detects_ranked_grasps_with_stage_timings(checkpoint, tiny_dataset) -> None:
    detector = GraspDetector.from_checkpoint(checkpoint)
    points = frame_cloud(tiny_dataset)
    result = detector.detect(points, DetectOptions(max_grasps=20, collision_check=False))
    assert 0 < len(result.grasps) <= 20
    assert (np.diff(result.grasps.scores) <= 0).all()
    assert set(result.timings_ms) == {"preprocess", "backbone", "seeding", "approach", "grouping", "swadnet",
                                      "decode", "collision", "nms"}
    assert (result.grasps.widths >= 0).all() and (result.grasps.widths <= 0.1 + 1e-6).all()
    checked = detector.detect(points, DetectOptions(max_grasps=1000))
    assert len(checked.grasps) <= len(detector.detect(points, DetectOptions(max_grasps=1000,
                                                                            collision_check=False)).grasps)


def test_empty_workspace_and_balanced_without_segmentation(checkpoint, tiny_dataset) -> None:
    detector = GraspDetector.from_checkpoint(checkpoint)
    points = frame_cloud(tiny_dataset)
    far = np.array([[10.0, 10.0, 10.0], [11.0, 11.0, 11.0]])
    assert len(detector.detect(points, DetectOptions(workspace=far)).grasps) == 0
    with pytest.raises(ValueError, match="segmentation"):
        detector.detect(points, DetectOptions(balanced=True))
    instance = np.ones(len(points), dtype=np.int64)
    assert len(detector.detect(points, DetectOptions(balanced=True, collision_check=False), instance).grasps)


def test_corrupt_or_foreign_checkpoint_fails_with_one_line(tmp_path) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        GraspDetector.from_checkpoint(bad)
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a graspd checkpoint"):
        GraspDetector.from_checkpoint(tmp_path / "other.pt")
    with pytest.raises(FileNotFoundError):
        GraspDetector.from_checkpoint(tmp_path / "missing.pt")


def test_num_seeds_overrides_the_models_count(checkpoint, tiny_dataset) -> None:
    detector = GraspDetector.from_checkpoint(checkpoint)
    xyz = torch.from_numpy(frame_cloud(tiny_dataset)[:2000])[None]
    with torch.no_grad():
        assert detector.network(xyz, num_seeds=7).seed_index.shape == (1, 7)
        assert detector.network(xyz).seed_index.shape == (1, detector.config.num_seeds)
    with pytest.raises(ValueError, match="num_seeds"):
        DetectOptions(num_seeds=0)
    with pytest.raises(ValueError, match="grasps_per_seed"):
        DetectOptions(grasps_per_seed=0)
    with pytest.raises(ValueError, match="rank_discount"):
        DetectOptions(rank_discount=0.0)


@pytest.mark.parametrize("grasps_per_seed", [1, 3])
def test_lazy_collision_check_keeps_the_same_grasps(grasps_per_seed, tiny_dataset) -> None:
    from graspd.models.collision_detector import ModelFreeCollisionDetector
    from graspd.models.shipped import SHIPPED_GRASP_CHECKPOINT

    detector = GraspDetector.from_checkpoint(SHIPPED_GRASP_CHECKPOINT)
    options = DetectOptions(max_grasps=1000, grasps_per_seed=grasps_per_seed, num_seeds=1024)
    cloud, grasps = detector.decode(frame_cloud(tiny_dataset), options)
    assert len(grasps) > 512
    free = ~ModelFreeCollisionDetector(cloud, detector.collision).detect(grasps).collision
    expected = grasps[free].nms().top_k(1000)
    np.testing.assert_array_equal(detector.finish(cloud, grasps, options).array, expected.array)
