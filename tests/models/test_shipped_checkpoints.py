"""The checkpoints shipped in models/checkpoints/: model cards, loading, and grasps on a
rendered YCB pile that pass the evaluator's collision check."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from graspd.core.camera import REALSENSE_D435, depth_to_points
from graspd.core.transforms import look_at_poses, transform_points
from graspd.models.checkpoint_io import (
    CARD_SHA256,
    CheckpointError,
    check_model_card,
    file_sha256,
    file_version,
    load_checkpoint,
)
from graspd.models.detector import DetectOptions, GraspDetector
from graspd.models.segmentation import PointSegmenter, load_segmenter
from graspd.models.shipped import SHIPPED_DIR, SHIPPED_GRASP_CHECKPOINT, SHIPPED_SEGMENTATION_CHECKPOINT

REPO = Path(__file__).resolve().parents[2]
SHIPPED_TOTAL_LIMIT = 60 * 1024 * 1024  # bytes: an install stays small
YCB_PILE = ("011_banana", "025_mug", "006_mustard_bottle", "037_scissors")  # small to large
TOP = 10
# Measured for the shipped erf-cpu (15160 steps: docs/RESULTS.md "The lr annealed again, on all
# 625 scenes") on packed piles of these objects, scene seeds 0-3: 10 of the top 10 pass on each,
# as for the 12410-step weights (budget-a320-prior); 10, 9, 9, 9 for the 10910-step weights
# (budget-p256-prior); 10 on each for the 8910-step weights (budget-l240-balanced), the
# 1750-step continuation (budget-t240) and the 4160-step weights (at threshold 0 and at GSNet's
# 0.01 alike; 2240 steps: 9, 8, 10, 10; 480 at 0.01: 7, 9, 7, 5); the network's model-free
# check sees only the visible cloud. The test renders seed 0.
MIN_PASSING = 8


def test_model_cards_and_sizes() -> None:
    checkpoints = sorted(SHIPPED_DIR.rglob("*.pt"))  # the product's and the studies' (budget-*/)
    shipped = sorted(SHIPPED_DIR.glob("*.pt"))  # package data: what an install carries
    assert SHIPPED_GRASP_CHECKPOINT in shipped and SHIPPED_SEGMENTATION_CHECKPOINT in shipped
    assert sum(p.stat().st_size for p in shipped) <= SHIPPED_TOTAL_LIMIT
    for path in checkpoints:
        card = path.with_suffix(".md").read_text()
        for section in ("## Config", "## Data", "## Training", "## Metrics"):
            assert section in card, f"{path.with_suffix('.md').name} lacks {section}"
        quoted = CARD_SHA256.search(card)
        assert quoted and file_sha256(path).startswith(quoted.group(1)), f"{path.name}: another file's card"
        if path in shipped:  # the product's cards quote the whole hash
            assert len(quoted.group(1)) == 64 and file_version(path) in card
        state = load_checkpoint(path)  # which checks the card's hash itself
        if state["kind"] == "grasp":
            assert state["config"]["name"] == path.stem


def test_a_file_that_is_not_the_cards_is_refused_before_it_is_read(tmp_path) -> None:
    copy = tmp_path / "erf-cpu.pt"
    copy.write_bytes(SHIPPED_GRASP_CHECKPOINT.read_bytes())
    card = SHIPPED_GRASP_CHECKPOINT.with_suffix(".md").read_text()
    copy.with_suffix(".md").write_text(card)
    check_model_card(copy)  # the same bytes: accepted
    data = bytearray(copy.read_bytes())
    data[len(data) // 2] ^= 0x01  # one flipped bit in the weights
    copy.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="does not match its model card erf-cpu.md"):
        load_checkpoint(copy)
    copy.with_suffix(".md").write_text(card.replace("SHA-256", "hash"))  # a card without a hash
    check_model_card(copy)


def test_shipped_segmenter_loads() -> None:
    segmenter = load_segmenter(SHIPPED_SEGMENTATION_CHECKPOINT)
    assert isinstance(segmenter, PointSegmenter) and segmenter.metadata["steps"] > 0


@pytest.fixture(scope="module")
def ycb_pile(ycb):
    from graspd.evaluation.protocol import model_points
    from graspd.labels.object_mesh import load_object_mesh
    from graspd.sim_client.objects import ycb_models
    from graspd.sim_client.rendering import apply_depth_noise, render_frame
    from graspd.sim_client.scene import SceneConfig, build_scene

    models = [m for m in ycb_models(ycb) if m.name in YCB_PILE]
    config = SceneConfig(min_objects=len(models), max_objects=len(models), mode="packed")
    T_world_cam = look_at_poses(np.array([[0.0, -0.35, 0.55]]), np.zeros((1, 3)))[0]
    with build_scene(models, config, seed=0) as scene:
        frame = render_frame(scene, REALSENSE_D435, T_world_cam)
        T_cam_world = np.linalg.inv(T_world_cam)
        objects = []
        for placed in scene.objects:
            points = model_points(load_object_mesh(placed.model.mesh, scale=placed.model.scale))
            T = T_cam_world @ placed.T_world_obj
            objects.append(transform_points(T, points))
    depth = apply_depth_noise(frame.depth, np.random.default_rng(0))
    return depth_to_points(depth, REALSENSE_D435)[0], objects, T_cam_world


def test_shipped_grasp_network_detects_collision_free_grasps_on_ycb(ycb_pile) -> None:
    from graspd.evaluation.protocol import collision_and_empty, make_table_points

    cloud, objects, T_cam_world = ycb_pile
    assert len(objects) >= 3
    detector = GraspDetector.from_checkpoint(SHIPPED_GRASP_CHECKPOINT)
    assert detector.metadata["steps"] > 0
    grasps = detector.detect(cloud, DetectOptions(max_grasps=TOP)).grasps
    assert len(grasps) == TOP
    scene_points = np.concatenate([*objects, make_table_points(T_cam_world)])
    collision, empty = collision_and_empty(grasps, scene_points)
    passing = ~collision & ~empty
    assert passing.sum() >= MIN_PASSING, (f"{passing.sum()} of the top {TOP} pass the collision check "
                                          f"({collision.sum()} collide, {empty.sum()} empty)")


def test_card_rewrite_in_place_keeps_the_weights_and_the_data_sentence(tmp_path: Path) -> None:
    """tools/ship_checkpoint.py CKPT --out CKPT (new reports for a shipped file) where the
    training data is not on the machine: the bytes, and the card's data sentence, stay."""
    tool = REPO / "tools" / "ship_checkpoint.py"
    report = REPO / "docs" / "results" / "grasps-per-seed" / "seen_erf-cpu-prior.json"
    if not tool.is_file() or not report.is_file():
        pytest.skip("needs the repository checkout (tools/, docs/results/)")
    checkpoint = tmp_path / SHIPPED_GRASP_CHECKPOINT.name
    shutil.copy(SHIPPED_GRASP_CHECKPOINT, checkpoint)
    shutil.copy(SHIPPED_GRASP_CHECKPOINT.with_suffix(".md"), checkpoint.with_suffix(".md"))
    digest, card_before = file_sha256(checkpoint), checkpoint.with_suffix(".md").read_text()
    subprocess.run([sys.executable, str(tool), str(checkpoint), "--out", str(checkpoint),
                    f"--metrics=seen={report}", "--command", "grasp-train ..."],
                   check=True, cwd=tmp_path, capture_output=True)  # cwd: no data/ to read
    card = checkpoint.with_suffix(".md").read_text()
    assert file_sha256(checkpoint) == digest
    check_model_card(checkpoint)
    section = "## Data\n"
    data_sentence = card_before.split(section)[1].split("\n")[0]
    assert card.split(section)[1].split("\n")[0] == data_sentence and "?" not in data_sentence
    assert f"| seen | {json.loads(report.read_text())['AP']:.2f} |" in card
