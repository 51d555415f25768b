"""Could a re-ranker of a detector's candidates pick sounder grasps? An offline study of
tools/candidate_dump.py's records (docs/results/journal/2026-12-25-candidate-ranking.md).

For each candidate within the hand's reach (approach within 60 degrees of straight down,
width within the stroke) it computes what the observed cloud says about its contacts
(open3d normals, oriented to the camera, table plane removed): the cosine between the
closing axis and the mean normal of the contact patch on the camera's side (`cos_seen`)
and on the far side (`cos_far`), and the points between the pads; it fits a logistic
regression of "force-closure at mu <= 0.5" on those, the network's score, depth, width and
approach on one record set and scores the other: the share of attempts whose best grasp
after grasp NMS is sound, by the network's score and by the fit, both ways round.

    python tools/rerank_study.py runs/dump-household runs/dump-large
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import open3d as o3d

from graspd.core.grasp_set import NMS_ROTATION_THRESH, NMS_TRANSLATION_THRESH, GraspSet, nms_keep_indices
from graspd.sim_client.grasp_choice import MAX_APPROACH_ANGLE_DEG
from graspd.sim_client.panda_hand import PANDA_MAX_OPENING

SOUND_MU = 0.5  # the selection scenes' object friction
PAD_HALF_LENGTH = 0.01  # m: the slab along the approach the pads touch
PATCH = 0.004  # m: the contact patch, inward from the outermost point on each side
FEATURES = ("score", "cos_seen", "cos_far", "depth_1cm", "depth_2cm", "at_stroke", "width", "down",
            "log_points")


def contact_features(points: np.ndarray, cam: np.ndarray, grasps: GraspSet) -> np.ndarray:
    """(N, 3): cos_seen, cos_far (NaN where fewer than 5 points lie between the pads), points."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    _, table = cloud.segment_plane(0.004, 3, 200)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.01, max_nn=30))
    cloud.orient_normals_towards_camera_location(cam[:3, 3])
    keep = np.ones(len(points), dtype=bool)
    keep[table] = False
    cloud_points, normals = points[keep], np.asarray(cloud.normals)[keep]
    out = np.full((len(grasps), 3), np.nan)
    centres, rotations = grasps.contact_points, grasps.rotations.astype(np.float64)
    for i in range(len(grasps)):
        local = (cloud_points - centres[i]) @ rotations[i]  # approach, closing, height
        half = 0.5 * float(grasps.widths[i]) + 0.002
        between = ((np.abs(local[:, 0]) < PAD_HALF_LENGTH) & (np.abs(local[:, 2]) < 0.5 * grasps.heights[i])
                   & (np.abs(local[:, 1]) < half))
        out[i, 2] = between.sum()
        if between.sum() < 5:
            continue
        closing, local_normals = local[between, 1], normals[between] @ rotations[i]
        seen_side = 1.0 if ((cam[:3, 3] - centres[i]) @ rotations[i])[1] > 0 else -1.0
        cos = {}
        patches = ((-1.0, closing <= closing.min() + PATCH), (1.0, closing >= closing.max() - PATCH))
        for side, patch in patches:
            mean = local_normals[patch].mean(axis=0)
            cos[side] = side * mean[1] / max(np.linalg.norm(mean), 1e-9)
        out[i, 0], out[i, 1] = cos[seen_side], cos[-seen_side]
    return out


def load_records(folder: Path) -> list[tuple[GraspSet, np.ndarray, np.ndarray]]:
    """Per attempt: the reachable candidates, their FEATURES and whether each is sound."""
    records = []
    for path in sorted(folder.glob("*.npz")):
        data = np.load(path)
        grasps = GraspSet(data["grasps"])
        down = -grasps.approaches[:, 2]
        reach = (down >= np.cos(np.radians(MAX_APPROACH_ANGLE_DEG))) & (grasps.widths <= PANDA_MAX_OPENING)
        grasps, mu = grasps[reach], data["mu"][reach]
        if not len(grasps):
            continue
        contacts = contact_features(data["points"], data["cam"], grasps)
        depth_cm = np.round(grasps.depths * 100)
        features = np.c_[grasps.scores, np.nan_to_num(contacts[:, 0]), np.nan_to_num(contacts[:, 1]),
                         depth_cm == 1, depth_cm == 2, grasps.widths >= PANDA_MAX_OPENING - 1e-4,
                         grasps.widths * 10, down[reach], np.log1p(contacts[:, 2])]
        records.append((grasps, features, (mu > 0) & (mu <= SOUND_MU + 1e-6)))
    if not records:
        raise SystemExit(f"{folder}: no records with candidates in the hand's reach")
    return records


def fit_logistic(records, l2: float = 1e-2, iterations: int = 50):
    """Newton's method on the standardised features; returns the logit function and weights."""
    x = np.concatenate([r[1] for r in records]).astype(np.float64)
    y = np.concatenate([r[2] for r in records]).astype(np.float64)
    mean, scale = x.mean(axis=0), x.std(axis=0) + 1e-9

    def design(features: np.ndarray) -> np.ndarray:
        return np.c_[(features - mean) / scale, np.ones(len(features))]

    z, w = design(x), np.zeros(x.shape[1] + 1)
    ridge = l2 * np.r_[np.ones(x.shape[1]), 0.0]
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-z @ w))
        gradient = z.T @ (p - y) / len(y) + ridge * w
        hessian = (z * (p * (1 - p))[:, None]).T @ z / len(y) + np.diag(ridge + 1e-9)
        w -= np.linalg.solve(hessian, gradient)
    return (lambda features: design(features) @ w), w


def best_after_nms_sound(records, rank) -> tuple[float, float]:
    """Share of attempts whose best grasp after grasp NMS is sound, and of their best five."""
    top1, top5 = [], []
    for grasps, features, sound in records:
        scores = rank(grasps, features).astype(np.float32)
        keep = nms_keep_indices(grasps.translations, grasps.rotations, scores,
                                NMS_TRANSLATION_THRESH, NMS_ROTATION_THRESH)
        top1.append(sound[keep[0]])
        top5.append(sound[keep[:5]].mean())
    return float(np.mean(top1)), float(np.mean(top5))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("first", type=Path, help="candidate_dump records")
    parser.add_argument("second", type=Path, help="candidate_dump records of other scenes")
    args = parser.parse_args()
    sets = {args.first: load_records(args.first), args.second: load_records(args.second)}
    for train, test in ((args.first, args.second), (args.second, args.first)):
        logit, weights = fit_logistic(sets[train])
        records = sets[test]
        sound = np.concatenate([r[2] for r in records]).mean()
        print(f"fit on {train} ({len(sets[train])} attempts), scored on {test} ({len(records)} attempts, "
              f"{sound:.3f} of candidates sound)")
        named = zip(FEATURES + ("bias",), weights, strict=True)
        print("  weights: " + ", ".join(f"{n} {v:+.2f}" for n, v in named))
        for name, rank in (("network score", lambda g, f: g.scores),
                           ("fit", lambda g, f, logit=logit: logit(f)),
                           ("score x fit", lambda g, f, logit=logit: g.scores / (1.0 + np.exp(-logit(f))))):
            top1, top5 = best_after_nms_sound(records, rank)
            print(f"  {name:14s} best sound {top1:.3f}, best five {top5:.3f}")


if __name__ == "__main__":
    main()
