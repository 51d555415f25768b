"""Could a re-ranker of a detector's candidates pick sounder grasps? An offline study of
tools/candidate_dump.py's records (docs/results/journal/2026-12-25-candidate-ranking.md).

For each candidate within the hand's reach (approach within 60 degrees of straight down,
width within the stroke) it measures what the observed cloud shows of its contacts
(``contact_evidence``: open3d normals, oriented to the camera, of the contact patches on the
camera's side and the far side, and the points between the pads), fits a logistic
regression of "force-closure at mu <= 0.5" (the scenes' friction) on those, the network's
score, depth bin, width and approach on the --fit records, and prints, on the --score
records, the share of attempts whose best candidate after grasp NMS is sound and of their
best five, ranked by the network's score, by the fit and by score x P(sound).

    python tools/rerank_study.py --fit runs/dump-large-train runs/dump-pile-train \\
        --score runs/dump-large runs/dump-household
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import open3d as o3d

from graspd.core.discretisation import DEPTHS
from graspd.core.grasp_set import NMS_ROTATION_THRESH, NMS_TRANSLATION_THRESH, GraspSet, nms_keep_indices
from graspd.sim_client.grasp_choice import MAX_APPROACH_ANGLE_DEG
from graspd.sim_client.hand_collision import TABLE_POINT_HEIGHT
from graspd.sim_client.panda_hand import PANDA_MAX_OPENING

SOUND_MU = 0.5  # the recorded scenes' object friction
FEATURES = ("score", "cos_seen", "cos_far", "depth_bin_0", "depth_bin_1", "at_stroke", "width_dm", "down",
            "log_points")
PAD_HALF_LENGTH = 0.01  # m: the slab along the approach the pads touch (the Panda's pads are ~2 cm)
PATCH = 0.004  # m: a contact patch, inward from the outermost point between the pads on its side
NORMAL_RADIUS = 0.01  # m: open3d's normal neighbourhood
MIN_POINTS = 5  # between the pads, for a contact to be measured


def contact_evidence(points_world: np.ndarray, camera_position: np.ndarray, grasps: GraspSet) -> np.ndarray:
    """(N, 3) per world-frame grasp: the cosine between the closing axis and the mean outward
    normal of the contact patch on the side facing the camera (`cos_seen`), the same on the
    far side (`cos_far`; 0 where fewer than MIN_POINTS lie between the pads), and the count of
    observed points between the pads. Normals: open3d's, oriented to the camera, table left out."""
    points = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    points = points[points[:, 2] > TABLE_POINT_HEIGHT]
    out = np.zeros((len(grasps), 3))
    if len(points) < MIN_POINTS or not len(grasps):
        return out
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=NORMAL_RADIUS, max_nn=30))
    cloud.orient_normals_towards_camera_location(np.asarray(camera_position, dtype=np.float64))
    normals = np.asarray(cloud.normals)
    centres, rotations = grasps.contact_points, grasps.rotations.astype(np.float64)
    for i in range(len(grasps)):
        local = (points - centres[i]) @ rotations[i]  # approach, closing, height
        half = 0.5 * float(grasps.widths[i]) + 0.002
        between = ((np.abs(local[:, 0]) < PAD_HALF_LENGTH) & (np.abs(local[:, 2]) < 0.5 * grasps.heights[i])
                   & (np.abs(local[:, 1]) < half))
        out[i, 2] = between.sum()
        if out[i, 2] < MIN_POINTS:
            continue
        closing, local_normals = local[between, 1], normals[between] @ rotations[i]
        seen = 1.0 if ((camera_position - centres[i]) @ rotations[i])[1] > 0 else -1.0
        for column, side in ((0, seen), (1, -seen)):
            patch = closing >= closing.max() - PATCH if side > 0 else closing <= closing.min() + PATCH
            mean = local_normals[patch].mean(axis=0)
            out[i, column] = side * mean[1] / max(float(np.linalg.norm(mean)), 1e-9)
    return out


def candidate_features(points_world: np.ndarray, camera_position: np.ndarray, grasps: GraspSet) -> np.ndarray:
    """(N, len(FEATURES)) float64: the re-ranker.s inputs for world-frame grasps."""
    evidence = contact_evidence(points_world, camera_position, grasps)
    depth_bin = np.abs(grasps.depths[:, None] - np.asarray(DEPTHS)[None]).argmin(axis=1)
    down = -grasps.approaches.astype(np.float64)[:, 2]
    return np.c_[grasps.scores, evidence[:, 0], evidence[:, 1], depth_bin == 0, depth_bin == 1,
                 grasps.widths >= PANDA_MAX_OPENING - 1e-4, grasps.widths * 10.0, down,
                 np.log1p(evidence[:, 2])].astype(np.float64)

Record = tuple[GraspSet, np.ndarray, np.ndarray]  # reachable candidates, their FEATURES, sound or not


def load_records(folder: Path) -> list[Record]:
    records = []
    for path in sorted(folder.glob("*.npz")):
        data = np.load(path)
        grasps = GraspSet(data["grasps"])
        reach = ((-grasps.approaches[:, 2] >= np.cos(np.radians(MAX_APPROACH_ANGLE_DEG)))
                 & (grasps.widths <= PANDA_MAX_OPENING))
        grasps, mu = grasps[reach], data["mu"][reach]
        if len(grasps):
            features = candidate_features(data["points"], data["cam"][:3, 3], grasps)
            records.append((grasps, features, (mu > 0) & (mu <= SOUND_MU + 1e-6)))
    if not records:
        raise SystemExit(f"{folder}: no records with candidates in the hand's reach")
    return records


class Logistic:
    """P(sound) = sigmoid(((x - mean) / scale) @ weights + bias)."""

    def __init__(self, mean: np.ndarray, scale: np.ndarray, weights: np.ndarray, bias: float) -> None:
        self.mean, self.scale, self.weights, self.bias = mean, scale, weights, bias

    def logits(self, features: np.ndarray) -> np.ndarray:
        return ((features - self.mean) / self.scale) @ self.weights + self.bias

    def probabilities(self, features: np.ndarray) -> np.ndarray:
        return 1.0 / (1.0 + np.exp(-self.logits(features)))


def fit(records: list[Record], l2: float = 1e-2, iterations: int = 50) -> Logistic:
    """Ridge-regularised logistic regression by Newton's method on standardised features."""
    x = np.concatenate([r[1] for r in records])
    y = np.concatenate([r[2] for r in records]).astype(np.float64)
    mean, scale = x.mean(axis=0), x.std(axis=0) + 1e-9
    z = np.c_[(x - mean) / scale, np.ones(len(x))]
    w = np.zeros(z.shape[1])
    ridge = l2 * np.r_[np.ones(x.shape[1]), 0.0]
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-z @ w))
        gradient = z.T @ (p - y) / len(y) + ridge * w
        hessian = (z * (p * (1 - p))[:, None]).T @ z / len(y) + np.diag(ridge + 1e-9)
        w -= np.linalg.solve(hessian, gradient)
    return Logistic(mean, scale, w[:-1], float(w[-1]))


def best_sound(records: list[Record], rank) -> tuple[float, float]:
    """Share of attempts whose best grasp after grasp NMS is sound, and of their best five."""
    top1, top5 = [], []
    for grasps, features, sound in records:
        scores = np.asarray(rank(grasps, features), dtype=np.float32)
        keep = nms_keep_indices(grasps.translations, grasps.rotations, scores,
                                NMS_TRANSLATION_THRESH, NMS_ROTATION_THRESH)
        top1.append(sound[keep[0]])
        top5.append(sound[keep[:5]].mean())
    return float(np.mean(top1)), float(np.mean(top5))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fit", type=Path, nargs="+", required=True, help="dump folders to fit")
    parser.add_argument("--score", type=Path, nargs="+", required=True, help="dump folders to score")
    args = parser.parse_args()
    training = [r for folder in args.fit for r in load_records(folder)]
    model = fit(training)
    sound = np.concatenate([r[2] for r in training]).mean()
    folders = ", ".join(map(str, args.fit))
    print(f"fit on {len(training)} attempts ({folders}), {sound:.3f} of candidates sound")
    named = zip(FEATURES, model.weights, strict=True)
    print("  weights: " + ", ".join(f"{n} {v:+.2f}" for n, v in named) + f", bias {model.bias:+.2f}")
    for folder in args.score:
        records = load_records(folder)
        print(f"{folder}: {len(records)} attempts")
        for name, rank in (("network score", lambda g, f: g.scores),
                           ("fit", lambda g, f: model.logits(f)),
                           ("score x fit", lambda g, f: g.scores * model.probabilities(f))):
            top1, top5 = best_sound(records, rank)
            print(f"  {name:14s} best sound {top1:.3f}, best five {top5:.3f}")


if __name__ == "__main__":
    main()
