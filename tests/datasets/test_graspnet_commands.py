"""GraspNet-1Billion data through the commands: grasp-train and grasp-segtrain on its train
split, grasp-eval on a test split (oracle, random, saved predictions, the shipped detector), on
a fixture in the published layout (tests/datasets/graspnet_fixture.py)."""

from __future__ import annotations

import json

import pytest

from graspd.datasets.samples import GraspNetDataset, SampleConfig, training_frames
from graspd.evaluation.benchmark import GraspNetSplitReader, oracle_grasps
from graspd.evaluation.eval_cli import main as eval_main
from graspd.models.checkpoint_io import load_checkpoint
from graspd.models.segmentation import CHECKPOINT_KIND
from graspd.training.segmenter_cli import main as segtrain_main
from graspd.training.segmenter_training import FINAL_WEIGHTS
from graspd.training.train_cli import main as train_main

from ..conftest import REPO_ROOT, tiny_model_config
from .graspnet_fixture import make_graspnet_root

SHIPPED = REPO_ROOT / "models" / "checkpoints" / "erf-cpu.pt"


@pytest.fixture(scope="module")
def graspnet_root(tmp_path_factory):
    """The fixture's frame as scene 0 (train split) and scene 100 (the first seen test scene), by
    both cameras."""
    return make_graspnet_root(tmp_path_factory.mktemp("graspnet"), scenes=(0, 100),
                              cameras=("realsense", "kinect"))[0]


def run_eval(root, tmp_path, *args: str) -> dict:
    out = tmp_path / "report.json"
    assert eval_main(["--data", str(root), "--split", "seen", *args, "--out", str(out)]) == 0
    return json.loads(out.read_text())


def test_grasp_eval_scores_a_graspnet_test_split(graspnet_root, tmp_path) -> None:
    oracle = run_eval(graspnet_root, tmp_path, "--oracle")
    assert oracle["frames"] == 1 and oracle["split"] == "seen"
    # Labelled grasps (at most 10 an object, 2 objects: AP counts 50), placed by the meta poses:
    # a wrong pose or frame would put them off the objects and score about 0.
    assert oracle["AP"] > 20
    random = run_eval(graspnet_root, tmp_path, "--random")
    assert oracle["AP"] > 3 * random["AP"]
    # The same grasps saved in graspnet-baseline's dump layout score the same.
    frame = next(GraspNetSplitReader(graspnet_root, "seen").frames())
    assert (frame.scene, frame.frame) == (100, 0)
    dump = tmp_path / "dump" / "scene_0100" / "realsense"
    dump.mkdir(parents=True)
    oracle_grasps(frame).save_npy(dump / "0000.npy")
    saved = run_eval(graspnet_root, tmp_path, "--predictions", str(tmp_path / "dump"))
    assert saved["AP"] == pytest.approx(oracle["AP"], abs=1e-6)
    detected = run_eval(graspnet_root, tmp_path, "--checkpoint", str(SHIPPED))
    assert detected["frames"] == 1 and 0 <= detected["AP"] <= 100
    assert detected["checkpoint_version"] and detected["source"].startswith("checkpoint:")


@pytest.mark.parametrize("args, message", [
    ([], "name its test split"),
    (["--split", "train"], "test splits are seen, similar and novel"),
    (["--split", "novel"], "holds no realsense frame of GraspNet-1Billion's novel split"),
])
def test_grasp_eval_names_what_is_wrong_with_a_graspnet_request(graspnet_root, tmp_path, capsys,
                                                                args, message) -> None:
    out = str(tmp_path / "r.json")
    assert eval_main(["--data", str(graspnet_root), *args, "--oracle", "--out", out]) == 2
    assert message in capsys.readouterr().err


def test_grasp_train_reads_the_graspnet_train_split(graspnet_root, tmp_path, capsys) -> None:
    config = tmp_path / "tiny.json"
    config.write_text(json.dumps(tiny_model_config().to_dict()))
    out = tmp_path / "run"
    base = ["--data", str(graspnet_root), "--config", str(config), "--batch-size", "1", "--max-steps", "1"]
    args = [*base, "--out", str(out)]
    assert train_main(args) == 0
    weights = load_checkpoint(out / "tiny.pt", kind="grasp")
    assert weights["metadata"]["train_config"]["camera"] == "realsense"
    assert weights["metadata"]["steps"] == 1
    # The train split's frames only: scene 0 of the fixture's 0 and 100.
    frames = training_frames(graspnet_root, SampleConfig(), seed=0)
    assert isinstance(frames, GraspNetDataset) and frames.frames == [(0, 0)]
    assert train_main([*args, "--max-steps", "2", "--resume", "--camera", "kinect"]) == 2
    assert "camera: 'realsense' -> 'kinect'" in capsys.readouterr().err
    assert train_main([*base, "--out", str(tmp_path / "kinect"), "--camera", "kinect"]) == 0
    assert train_main([*base, "--out", str(tmp_path / "many"), "--scenes", "101"]) == 2
    assert "scenes must be in [1, 100]" in capsys.readouterr().err
    assert train_main([*base, "--out", str(tmp_path / "two"), "--scenes", "2"]) == 2
    assert "GraspNet scene not found" in capsys.readouterr().err  # scene 1 is not there


def test_grasp_segtrain_reads_the_graspnet_train_split(graspnet_root, tmp_path) -> None:
    out = tmp_path / "seg"
    assert segtrain_main(["--data", str(graspnet_root), "--out", str(out), "--batch-size", "1",
                          "--max-steps", "1", "--camera", "kinect"]) == 0
    weights = load_checkpoint(out / FINAL_WEIGHTS, kind=CHECKPOINT_KIND)
    assert weights["metadata"]["train_config"]["camera"] == "kinect"
