"""Golden test: the shipped erf-cpu's top 10 grasps on a procedural scene, against the committed
tests/models/golden/erf-cpu-top10.json.

A change anywhere in the pipeline (preprocessing, the network, seeding, decoding, the collision
check, NMS) that moves what the shipped weights return shows up here. When the change is
meant (new weights, a fixed bug), regenerate the file and say why in the commit:

    GRASPD_REGENERATE_GOLDEN=1 .venv/bin/python -m pytest tests/models/test_golden.py

Grasps are matched one to one within tolerances, not by rank: two grasps whose scores differ
in the fourth decimal may swap places on another CPU's float summation order.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from graspd.core.grasp_set import GraspSet
from graspd.models.detector import DetectOptions, GraspDetector
from graspd.models.shipped import SHIPPED_GRASP_CHECKPOINT

GOLDEN = Path(__file__).parent / "golden" / "erf-cpu-top10.json"
TOP = 10
POSITION_TOL_M = 1e-3
SCORE_TOL = 2e-3
WIDTH_TOL_M = 1e-3
ANGLE_TOL_DEG = 2.0


def procedural_scene(seed: int = 0) -> np.ndarray:
    """A camera-frame cloud (float32, metres): a table 0.6 m below the camera with two boxes
    and a cylinder on it, the surfaces a camera above would see, 1 mm depth noise."""
    rng = np.random.default_rng(seed)
    table = np.c_[rng.uniform(-0.25, 0.25, (20000, 2)), np.zeros(20000)]
    parts = [table]
    for (cx, cy), (sx, sy, sz) in (((-0.1, -0.05), (0.06, 0.04, 0.05)), ((0.08, -0.08), (0.03, 0.09, 0.03))):
        top = np.c_[rng.uniform(cx - sx / 2, cx + sx / 2, 3000), rng.uniform(cy - sy / 2, cy + sy / 2, 3000),
                    np.full(3000, sz)]
        side = np.c_[np.full(1500, cx - sx / 2), rng.uniform(cy - sy / 2, cy + sy / 2, 1500),
                     rng.uniform(0, sz, 1500)]
        parts += [top, side]
    # A cylinder (radius 2.5 cm, 8 cm high): the half of its side facing -y, and its top disc.
    angle, height = rng.uniform(-np.pi / 2, np.pi / 2, 3000), rng.uniform(0, 0.08, 3000)
    parts.append(np.c_[0.05 + 0.025 * np.sin(angle), 0.1 - 0.025 * np.cos(angle), height])
    radius, theta = 0.025 * np.sqrt(rng.uniform(0, 1, 2000)), rng.uniform(0, 2 * np.pi, 2000)
    parts.append(np.c_[0.05 + radius * np.cos(theta), 0.1 + radius * np.sin(theta), np.full(2000, 0.08)])
    world = np.concatenate(parts)
    cloud = np.c_[world[:, 0], -world[:, 1], 0.6 - world[:, 2]]  # a camera looking straight down
    cloud[:, 2] += rng.normal(0, 0.001, len(cloud))
    return cloud.astype(np.float32)


def detect_top() -> GraspSet:
    torch.manual_seed(0)
    detector = GraspDetector.from_checkpoint(SHIPPED_GRASP_CHECKPOINT)
    return detector.detect(procedural_scene(), DetectOptions(max_grasps=TOP)).grasps


def as_json(grasps: GraspSet) -> dict:
    return {"checkpoint": SHIPPED_GRASP_CHECKPOINT.name, "grasps": [
        {"score": float(g.scores[0]), "width": float(g.widths[0]), "depth": float(g.depths[0]),
         "translation": g.translations[0].tolist(), "rotation": g.rotations[0].reshape(-1).tolist()}
        for g in (grasps[i:i + 1] for i in range(len(grasps)))]}


def test_shipped_erf_cpu_returns_the_golden_top_10() -> None:
    grasps = detect_top()
    if os.environ.get("GRASPD_REGENERATE_GOLDEN"):
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(json.dumps(as_json(grasps), indent=1) + "\n")
        pytest.skip(f"regenerated {GOLDEN}")
    golden = json.loads(GOLDEN.read_text())["grasps"]
    assert len(grasps) == len(golden) == TOP
    unmatched = list(range(len(grasps)))
    for g in golden:
        rotation = np.asarray(g["rotation"]).reshape(3, 3)
        for i in unmatched:
            cos = (np.trace(rotation.T @ grasps.rotations[i]) - 1) / 2
            if (np.linalg.norm(grasps.translations[i] - g["translation"]) <= POSITION_TOL_M
                    and abs(grasps.scores[i] - g["score"]) <= SCORE_TOL
                    and abs(grasps.widths[i] - g["width"]) <= WIDTH_TOL_M
                    and grasps.depths[i] == pytest.approx(g["depth"], abs=1e-6)
                    and np.degrees(np.arccos(np.clip(cos, -1, 1))) <= ANGLE_TOL_DEG):
                unmatched.remove(i)
                break
        else:
            found = json.dumps(as_json(grasps), indent=1)
            pytest.fail(f"golden grasp {g} not among the detections:\n{found}")
