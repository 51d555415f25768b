"""Antipodal refinement of decoded grasps against the observed cloud's normals, scored on a
split: an inference-side idea measured on data/val and not kept (docs/RESULTS.md
"Inference-side ideas").

    python bench/antipodal_refinement.py --data data/val [--checkpoint CKPT]
                                         [--trust 5 10 20] [--inplane] [--ycb DIR]

Per frame (the cloud grasp-eval gives the detector), the network's decoded grasps (the
detector's sampling, seed 0; scores > 0) are, for each trust region T degrees: rotated so
that the closing axis points along the normals open3d estimates (30 neighbours within 1.5
cm, oriented to the camera) at the visible contacts on the grasp's contact line (the
extreme points within 4 mm of it on either side, normals averaged over the 3 mm nearest
each finger), where that rotation is under T degrees (with --inplane: about the approach
axis only), the contact line's centre kept; then the detector's collision check and NMS.
T = 0 is the detector itself (its AP, checked against grasp-eval's, shows the pipeline here
is the detector's). Prints AP, AP0.8, AP0.4 and AP_S per T.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import open3d as o3d
import torch
from common import add_checkpoint_argument, add_ycb_argument  # bench/, beside this script

from graspd.core.grasp_set import ROTATION, TRANSLATION, GraspSet
from graspd.datasets.samples import cropped_cloud
from graspd.evaluation.benchmark import DETECTOR_KEEP, LabelledFrame, SplitReader, evaluate_split
from graspd.models.detector import DetectOptions, GraspDetector

NORMAL_RADIUS, NORMAL_NEIGHBOURS = 0.015, 30
LINE_BAND = 0.004  # metres from the contact line that count as on it
CONTACT_BAND = 0.003  # metres from the outermost point that count as the contact


def cloud_normals(cloud: np.ndarray) -> np.ndarray:
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.astype(np.float64)))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=NORMAL_RADIUS, max_nn=NORMAL_NEIGHBOURS))
    pc.orient_normals_towards_camera_location(np.zeros(3))
    return np.asarray(pc.normals)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector a onto unit vector b (Rodrigues)."""
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.clip(a @ b, -1.0, 1.0))
    if s < 1e-9:
        return np.eye(3)
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def refine(grasps: GraspSet, cloud: np.ndarray, normals: np.ndarray, trust_deg: float,
           inplane: bool) -> GraspSet:
    """grasps rotated towards the antipodal direction of their visible contacts (module docstring)."""
    out = grasps.array.copy()
    points = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.astype(np.float64)))
    tree = o3d.geometry.KDTreeFlann(points)
    R, d, w = grasps.rotations.astype(np.float64), grasps.depths, grasps.widths
    centres = grasps.translations + d[:, None] * R[:, :, 0]
    for k in range(len(grasps)):
        _, found, _ = tree.search_radius_vector_3d(centres[k], float(w[k] / 2 + 0.005))
        idx = np.asarray(found, dtype=np.int64)
        local = (cloud[idx] - centres[k]) @ R[k]
        on_line = ((np.abs(local[:, 0]) < LINE_BAND) & (np.abs(local[:, 2]) < LINE_BAND)
                   & (np.abs(local[:, 1]) <= w[k] / 2))
        if on_line.sum() < 2:
            continue
        y, n, closing = local[on_line, 1], normals[idx[on_line]], R[k][:, 1]
        target = np.zeros(3)
        plus, minus = n[y > y.max() - CONTACT_BAND].mean(0), n[y < y.min() + CONTACT_BAND].mean(0)
        if y.max() > 0 and plus @ closing > 0:  # a visible face towards the +y finger
            target += plus / np.linalg.norm(plus)
        if y.min() < 0 and minus @ closing < 0:
            target -= minus / np.linalg.norm(minus)
        if inplane:
            target -= (target @ R[k][:, 0]) * R[k][:, 0]
        if np.linalg.norm(target) < 1e-9:
            continue
        target /= np.linalg.norm(target)
        if np.degrees(np.arccos(np.clip(target @ closing, -1, 1))) > trust_deg:
            continue
        rotated = rotation_between(closing, target) @ R[k]
        out[k, ROTATION] = rotated.reshape(-1)
        out[k, TRANSLATION] = centres[k] - d[k] * rotated[:, 0]  # the contact line's centre stays
    return GraspSet(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True)
    add_checkpoint_argument(parser)
    add_ycb_argument(parser)
    parser.add_argument("--trust", type=float, nargs="+", default=[5.0, 10.0, 20.0], help="degrees")
    parser.add_argument("--inplane", action="store_true", help="rotate about the approach axis only")
    args = parser.parse_args()
    torch.set_num_threads(1)  # as the evaluations of docs/RESULTS.md
    detector = GraspDetector.from_checkpoint(args.checkpoint)
    options = DetectOptions(max_grasps=DETECTOR_KEEP)  # grasp-eval's
    cache: dict[tuple[int, int], tuple[np.ndarray, GraspSet, np.ndarray]] = {}

    def decoded(frame: LabelledFrame) -> tuple[np.ndarray, GraspSet, np.ndarray]:
        key = (frame.scene, frame.frame)
        if key not in cache:
            cloud, _ = cropped_cloud(frame.record)  # the cloud grasp-eval gives the detector
            cloud, grasps = detector.decode(cloud, options)
            cache[key] = cloud, grasps, cloud_normals(cloud)
        return cache[key]

    for trust in [0.0, *args.trust]:
        def grasps_of(frame: LabelledFrame, trust: float = trust) -> GraspSet:
            cloud, grasps, normals = decoded(frame)
            if trust > 0:
                grasps = refine(grasps, cloud, normals, trust, args.inplane)
            return detector.finish(cloud, grasps, options)  # collision check, NMS, top k

        report = evaluate_split(SplitReader(args.data, args.ycb), grasps_of)
        label = f"trust {trust:4.0f} deg" + (" (in plane)" if args.inplane and trust else "")
        print(f"{label}: AP {report['AP']:.2f}  "
              f"AP0.8 {report['AP0.8']:.2f}  AP0.4 {report['AP0.4']:.2f}  "
              f"AP_S {report['scale']['small']['AP']:.2f}", flush=True)


if __name__ == "__main__":
    main()
