"""Instance segmentation of a scene cloud for graspable balance sampling (GBS, paper Alg. 1).

Two segmenters share one interface, ``segment(points (N, 3)) -> instance (N,) int64`` with
0 = background (table, clutter, noise) and 1..K = objects, largest first (counted in the
points that were clustered: voxels for the fallback, sampled points for the network):
- ``PointSegmenter``: the paper's "pre-trained lightweight point-cloud segmentation network",
  UOIS-style (Xie et al.): a tiny sparse ResUNet predicts per point a foreground logit pair
  and the offset to its object's centre; foreground points moved by their offsets gather at
  the centres, where DBSCAN separates the objects (docs/CONVENTIONS.md "Network", GBS).
- ``PlaneDBSCANSegmenter``: the fallback without a checkpoint: RANSAC drops the table plane,
  DBSCAN splits the rest by proximity (objects that touch merge).
``load_segmenter(None)`` gives the fallback, ``load_segmenter(path)`` a trained network
(checkpoint kind "segmentation", models/checkpoint_io.py). ``instance_metrics`` scores a
segmentation with UOIS's overlap precision / recall / F-measure.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from torch import nn

from graspd.core.plane import fit_plane
from graspd.models.backbone import ResUNet, ResUNetConfig
from graspd.models.checkpoint_io import load_model, save_checkpoint
from graspd.models.config import CPU_NUM_POINTS, VOXEL_SIZE  # the grasp network's cloud and voxel
from graspd.models.sparse_conv import devoxelize, sparse_quantize

CHECKPOINT_KIND = "segmentation"  # models/checkpoint_io.py
# The tiny ResUNet of tests/training/test_train.py: a segmenter only needs coarse geometry,
# and it runs before the grasp network on a 2-core CPU. Features are ones (one channel).
SEGMENTER_RESUNET = ResUNetConfig(in_channels=1, out_channels=32, planes=(16, 16, 32, 32, 32, 32, 16, 16),
                                  init_channels=16)
# Offsets are regressed in centimetres: object centres lie 0-10 cm from their points, so the
# head's outputs are O(1) and SmoothL1 (beta 1) is quadratic below 1 cm, linear above.
OFFSET_UNIT = 0.01  # metres per offset-head unit
CLUSTER_EPS = 0.015  # metres between shifted points of one object (UOIS-style 1-2 cm)
# Predicted centres pile up: DBSCAN on 4.8k shifted points of a real frame took 217 ms (each
# has ~1k neighbours), on their 5 mm voxel centroids (~600) 2 ms with the same clusters.
CLUSTER_VOXEL = 0.005  # metres
CLUSTER_MIN_POINTS = 3  # DBSCAN core neighbourhood, in voxels: a 1 cm cube's pile fills a few
MIN_OBJECT_POINTS = 10  # smaller clusters -> background; a 1 cm cube gives ~10 of 15k samples
FOREGROUND_THRESHOLD = 0.5  # softmax probability of "object"
BACKGROUND = 0
PLANE_DBSCAN = "plane-dbscan"  # the name (flags, reports) of the model-free fallback segmenter


def _check_positive(owner: str, **values: float) -> None:
    for name, value in values.items():
        if not value > 0:
            raise ValueError(f"{owner}.{name} must be > 0, got {value!r}")


@dataclass(frozen=True)
class SegmenterConfig:
    """Sizes and clustering settings of a ``PointSegmenter``.

    backbone: the ResUNet (features of ones: in_channels channels of 1.0); voxel_size: metres;
    num_points: points of the cloud the network sees (sampled); cluster_voxel, cluster_eps
    (metres) and cluster_min_points: DBSCAN on the cluster_voxel voxel centroids of the
    centre-shifted foreground points; min_object_points: smaller clusters (in sampled points)
    are background; foreground_threshold: P(object).
    """

    backbone: ResUNetConfig = field(default_factory=lambda: SEGMENTER_RESUNET)
    voxel_size: float = VOXEL_SIZE
    num_points: int = CPU_NUM_POINTS  # as the CPU grasp configs sample
    cluster_voxel: float = CLUSTER_VOXEL
    cluster_eps: float = CLUSTER_EPS
    cluster_min_points: int = CLUSTER_MIN_POINTS
    min_object_points: int = MIN_OBJECT_POINTS
    foreground_threshold: float = FOREGROUND_THRESHOLD

    def __post_init__(self) -> None:
        _check_positive("SegmenterConfig", voxel_size=self.voxel_size, cluster_voxel=self.cluster_voxel,
                        cluster_eps=self.cluster_eps)
        if self.cluster_voxel > self.cluster_eps:
            raise ValueError(f"SegmenterConfig.cluster_voxel {self.cluster_voxel} must not exceed "
                             f"cluster_eps {self.cluster_eps}: the grid would decide the clusters")
        for name in ("num_points", "cluster_min_points", "min_object_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"SegmenterConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0 < self.foreground_threshold < 1:
            raise ValueError(f"SegmenterConfig.foreground_threshold must be in (0, 1), "
                             f"got {self.foreground_threshold}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> SegmenterConfig:
        values = dict(values)
        return cls(backbone=ResUNetConfig.from_dict(values.pop("backbone")), **values)


@runtime_checkable
class Segmenter(Protocol):
    """Anything that segments a cloud into object instances."""

    def segment(self, points: np.ndarray) -> np.ndarray:
        """points (N, 3) float, metres (camera frame) -> (N,) int64: 0 background, 1..K objects."""
        ...


@dataclass
class SegmenterOutput:
    """foreground_logits (B, 2, N) float (background, object); offsets (B, 3, N) float, metres:
    the vector from each point to its object's centre."""

    foreground_logits: torch.Tensor
    offsets: torch.Tensor


class PointSegmenter(nn.Module):
    """points -> voxels -> ResUNet -> per-point features -> 1x1 heads (foreground, offsets)."""

    def __init__(self, config: SegmenterConfig = SegmenterConfig()) -> None:
        super().__init__()
        self.config = config
        self.metadata: dict[str, Any] = {}  # a checkpoint's (load_segmenter)
        c = config.backbone.out_channels
        self.backbone = ResUNet(config.backbone)
        self.foreground = nn.Conv1d(c, 2, 1)
        self.offset = nn.Conv1d(c, 3, 1)

    def forward(self, points: torch.Tensor) -> SegmenterOutput:
        """points (B, N, 3) float32, metres -> SegmenterOutput (geometry enters through the
        voxel coordinates; features are ones, as in the grasp network)."""
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points must be (B, N, 3), got {tuple(points.shape)}")
        B, N, _ = points.shape
        coords, inverse = sparse_quantize(points, self.config.voxel_size)
        voxel_features = self.backbone.forward_ones(coords)
        features = devoxelize(voxel_features, inverse).view(B, N, -1).transpose(1, 2)
        return SegmenterOutput(self.foreground(features), self.offset(features) * OFFSET_UNIT)

    @torch.no_grad()
    def segment(self, points: np.ndarray, seed: int = 0) -> np.ndarray:
        """points (N, 3) float, metres -> instance (N,) int64 (0 background, 1..K objects).

        The network sees at most num_points of them (a seeded random subset); its foreground
        points, moved by their predicted offsets, are voxelised and the voxels clustered by
        DBSCAN; clusters under min_object_points and DBSCAN noise are background. Every input
        point then takes the label of its nearest sampled point.
        """
        cloud = _check_cloud(points)
        if not len(cloud):
            return np.zeros(0, dtype=np.int64)
        c = self.config
        rng = np.random.default_rng(seed)
        sample = None if len(cloud) <= c.num_points else rng.choice(len(cloud), c.num_points, replace=False)
        xyz = cloud if sample is None else cloud[sample]
        device = next(self.parameters()).device
        was_training = self.training
        self.eval()
        try:
            out = self(torch.from_numpy(xyz).to(device)[None])
        finally:
            self.train(was_training)
        prob = torch.softmax(out.foreground_logits[0], dim=0)[1].cpu().numpy()
        offsets = out.offsets[0].t().cpu().numpy()
        fg = np.flatnonzero(prob > c.foreground_threshold)
        labels = np.zeros(len(xyz), dtype=np.int64)
        if len(fg):
            centres, voxel = _voxel_means(xyz[fg] + offsets[fg], c.cluster_voxel)
            clusters = _dbscan(centres, c.cluster_eps, c.cluster_min_points)[voxel]
            labels[fg] = _relabel_by_size(clusters, c.min_object_points)
        return labels if sample is None else _propagate(xyz, labels, cloud)


@dataclass(frozen=True)
class PlaneDBSCANConfig:
    """voxel_size: downsampling before both steps (metres; DBSCAN on a voxelised cloud took
    35 ms when measured on 2 cores); plane_distance: RANSAC inlier distance and the height
    above the plane below which points are table (metres); ransac_iterations; cluster_eps
    (metres) and cluster_min_points: DBSCAN on the voxels above the table;
    min_object_voxels: smaller clusters are background; seed: the RANSAC's."""

    voxel_size: float = VOXEL_SIZE
    plane_distance: float = 0.006  # ~2 sigma of the D435-like depth noise at 0.85 m (ARCHITECTURE)
    ransac_iterations: int = 500
    cluster_eps: float = 0.01  # 2 voxels: surfaces are dense, gaps between objects often ~1 cm
    # A 1 cm cube shows ~4 voxels of 5 mm above the plane band; 4 and 4 scored F 0.956 on 24
    # "seen" frames, 5 and 8 0.950.
    cluster_min_points: int = 4
    min_object_voxels: int = 4
    seed: int = 0

    def __post_init__(self) -> None:
        _check_positive("PlaneDBSCANConfig", voxel_size=self.voxel_size, plane_distance=self.plane_distance,
                        cluster_eps=self.cluster_eps)
        for name in ("ransac_iterations", "cluster_min_points", "min_object_voxels"):
            if getattr(self, name) < 1:
                raise ValueError(f"PlaneDBSCANConfig.{name} must be >= 1, got {getattr(self, name)}")


RANSAC_N = 3  # points per plane hypothesis
RANSAC_BLOCK = 64  # hypotheses scored at once: a (points x 64) distance block
_ORIGIN_ON_PLANE = 0.05  # metres: closer than this, the origin cannot tell the table's top side


class PlaneDBSCANSegmenter:
    """Table plane by RANSAC, objects by DBSCAN: no learned weights.

    Assumes the table is the dominant plane of the cloud (a workspace crop) and that the
    camera (the origin of the camera frame) looks at its top; objects that touch each other
    come out as one instance.
    """

    def __init__(self, config: PlaneDBSCANConfig = PlaneDBSCANConfig()) -> None:
        self.config = config

    def segment(self, points: np.ndarray) -> np.ndarray:
        """points (N, 3) float, metres -> instance (N,) int64 (0 table / background, 1..K)."""
        cloud = _check_cloud(points)
        c = self.config
        centres, inverse = _voxel_means(cloud, c.voxel_size)
        labels = np.zeros(len(centres), dtype=np.int64)
        if len(centres) <= RANSAC_N:
            return labels[inverse]
        normal, offset, inliers = _ransac_plane(centres, c.plane_distance, c.ransac_iterations, c.seed)
        height = centres @ normal + offset
        # Orient the normal to the table's top: towards the camera, else towards the majority
        # of the points off the plane (objects stand on the table).
        if abs(offset) > _ORIGIN_ON_PLANE:
            sign = np.sign(offset)
        else:
            sign = 1.0 if (height > c.plane_distance).sum() >= (height < -c.plane_distance).sum() else -1.0
        above = np.flatnonzero(sign * height > c.plane_distance)
        above = np.setdiff1d(above, np.asarray(inliers, dtype=np.int64), assume_unique=True)
        if len(above):
            clusters = _dbscan(centres[above], c.cluster_eps, c.cluster_min_points)
            labels[above] = _relabel_by_size(clusters, c.min_object_voxels)
        return labels[inverse]


def _ransac_plane(points: np.ndarray, distance: float, iterations: int,
                  seed: int) -> tuple[np.ndarray, float, np.ndarray]:
    """The plane with the most points within ``distance`` of ``iterations`` three-point
    hypotheses (ties: the first), refit by least squares to those points -> (unit normal,
    offset, inlier indices), normal . p + offset = 0 on the plane.

    By hand rather than open3d's segment_plane, whose threads share one random generator: the
    same cloud and seed gave another table now and then (1 call in 12), and it held the GIL
    (60-70 ms on a 300 k-point table) where numpy releases it.
    """
    rng = np.random.default_rng(seed)
    picks = points[rng.integers(0, len(points), (iterations, RANSAC_N))]  # (I, 3, 3)
    normals = np.cross(picks[:, 1] - picks[:, 0], picks[:, 2] - picks[:, 0])
    length = np.linalg.norm(normals, axis=1)
    good = length > 1e-12  # three distinct, non-collinear points
    normals = normals[good] / length[good, None]
    offsets = -(normals * picks[good, 0]).sum(axis=1)
    counts = np.zeros(len(normals), dtype=np.int64)
    for start in range(0, len(normals), RANSAC_BLOCK):
        block = slice(start, start + RANSAC_BLOCK)
        counts[block] = (np.abs(points @ normals[block].T + offsets[block]) <= distance).sum(axis=0)
    if not len(counts):
        return np.array([0.0, 0.0, 1.0]), -float(points[:, 2].mean()), np.arange(len(points))
    best = int(np.argmax(counts))
    inliers = np.flatnonzero(np.abs(points @ normals[best] + offsets[best]) <= distance)
    centre, axes = fit_plane(points[inliers])
    normal = axes[2]
    offset = -float(normal @ centre)
    return normal, offset, np.flatnonzero(np.abs(points @ normal + offset) <= distance)


def load_segmenter(path: str | Path | None, device: str | torch.device = "cpu") -> Segmenter:
    """The trained PointSegmenter of a "segmentation" checkpoint in eval mode, or the
    PlaneDBSCANSegmenter fallback when path is None or PLANE_DBSCAN. Raises FileNotFoundError
    or CheckpointError (another kind of checkpoint, an unreadable file)."""
    if path is None or str(path) == PLANE_DBSCAN:
        return PlaneDBSCANSegmenter()
    def build(config: dict) -> PointSegmenter:
        return PointSegmenter(SegmenterConfig.from_dict(config))

    model, state = load_model(path, CHECKPOINT_KIND, build, map_location=device)
    model.metadata = state["metadata"]
    return model.to(device).eval()


def save_segmenter(path: str | Path, model: PointSegmenter, metadata: dict[str, Any] | None = None,
                   half: bool = True, extra: dict[str, Any] | None = None) -> None:
    """Write a "segmentation" checkpoint (float16 weights when half: the shipped form)."""
    save_checkpoint(path, CHECKPOINT_KIND, model.config.to_dict(), model.state_dict(), metadata,
                    half=half, extra=extra)


# -- quality ---------------------------------------------------------------------------------
CONFIDENT_F = 0.75  # UOIS's "%75": objects segmented with F-measure above 0.75


def instance_metrics(pred: np.ndarray, gt: np.ndarray, confident_f: float = CONFIDENT_F) -> dict[str, float]:
    """UOIS's overlap metrics (Xie et al., after Dave et al. 2019) of one segmentation.

    pred, gt: (N,) int labels of the same points, 0 = background, other values = instances
    (any ids). For each ground-truth object g and predicted object c: F(g, c) = the F-measure
    of precision |c & g| / |c| and recall |c & g| / |g|. Objects are matched one-to-one by the
    Hungarian algorithm maximising the summed F (scipy's linear_sum_assignment), then
        overlap_precision = sum over matches |c & g| / (points in any predicted object)
        overlap_recall    = sum over matches |c & g| / (points in any ground-truth object)
        overlap_f         = 2 P R / (P + R)  (0 when P = R = 0)
        mean_iou          = mean IoU |c & g| / |c | g| of the matches that overlap
        objects_075       = fraction of ground-truth objects matched with F > confident_f
    plus num_gt, num_pred, num_matched (matches that overlap). Edge cases as UOIS: nothing
    predicted for a non-empty scene gives P 1, R 0, F 0; objects predicted on an empty scene
    P 0, R 1, F 0; both empty 1, 1, 1 (mean_iou and objects_075 1 as well).
    """
    from scipy.optimize import linear_sum_assignment  # evaluation only: scipy is a training dependency

    pred, gt = np.asarray(pred).reshape(-1), np.asarray(gt).reshape(-1)
    if pred.shape != gt.shape:
        raise ValueError(f"pred and gt must label the same points, got {pred.shape} and {gt.shape}")
    gt_ids, gt_inv = np.unique(gt, return_inverse=True)
    pred_ids, pred_inv = np.unique(pred, return_inverse=True)
    # Count table of (gt label, predicted label) with background rows/columns dropped below.
    table = np.bincount(gt_inv * len(pred_ids) + pred_inv, minlength=len(gt_ids) * len(pred_ids))
    table = table.reshape(len(gt_ids), len(pred_ids))[gt_ids != BACKGROUND][:, pred_ids != BACKGROUND]
    num_gt, num_pred = table.shape
    counts = {"num_gt": float(num_gt), "num_pred": float(num_pred)}
    if num_gt == 0 or num_pred == 0:
        both = float(num_gt == num_pred)
        return {"overlap_precision": 1.0 if num_pred == 0 else 0.0,
                "overlap_recall": 1.0 if num_gt == 0 else 0.0, "overlap_f": both, "mean_iou": both,
                "objects_075": both, **counts, "num_matched": 0.0}
    gt_size = np.bincount(gt_inv)[gt_ids != BACKGROUND]
    pred_size = np.bincount(pred_inv)[pred_ids != BACKGROUND]
    tp = table.astype(np.float64)
    precision, recall = tp / pred_size[None, :], tp / gt_size[:, None]
    with np.errstate(invalid="ignore"):
        f = np.nan_to_num(2 * precision * recall / (precision + recall))
    rows, cols = linear_sum_assignment(f, maximize=True)
    matched_tp = tp[rows, cols]
    p, r = matched_tp.sum() / pred_size.sum(), matched_tp.sum() / gt_size.sum()
    overlapping = matched_tp > 0
    iou = matched_tp / (gt_size[rows] + pred_size[cols] - matched_tp)
    return {"overlap_precision": float(p), "overlap_recall": float(r),
            "overlap_f": float(2 * p * r / (p + r)) if p + r > 0 else 0.0,
            "mean_iou": float(iou[overlapping].mean()) if overlapping.any() else 0.0,
            "objects_075": float((f[rows, cols] > confident_f).sum() / num_gt), **counts,
            "num_matched": float(overlapping.sum())}


# -- shared steps ----------------------------------------------------------------------------
def _check_cloud(points: np.ndarray) -> np.ndarray:
    """(N, 3) finite float -> (N, 3) float32 C-contiguous; raises ValueError naming the problem."""
    cloud = np.asarray(points)
    if cloud.ndim != 2 or cloud.shape[1] != 3 or not np.issubdtype(cloud.dtype, np.floating):
        raise ValueError(f"points must be an (N, 3) float array, got {cloud.dtype} {cloud.shape}")
    if not np.isfinite(cloud).all():
        raise ValueError("points must be finite (drop the depth image's missing returns first)")
    return np.ascontiguousarray(cloud, dtype=np.float32)


def _dbscan(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """DBSCAN: (M, 3) -> (M,) int64 cluster ids, -1 = noise; open3d's ``cluster_dbscan``
    labels exactly (tests/models/test_segmentation.py), from scipy's k-d tree and graph
    components, which release the GIL where open3d's holds it for the whole clustering (2.8 s
    on a 155 k-point rough plane, with every gRPC thread of the server waiting).

    A point with at least min_points points (itself included) within eps is a core point;
    clusters are the connected groups of core points, numbered as a scan in index order finds
    them (by their lowest core point); a border point joins the first-found cluster among its
    core neighbours.
    """
    n = len(points)
    labels = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return labels
    pairs = cKDTree(np.asarray(points, dtype=np.float64)).query_pairs(eps, output_type="ndarray")
    a, b = pairs[:, 0], pairs[:, 1]
    core = np.bincount(pairs.ravel(), minlength=n) + 1 >= min_points
    if not core.any():
        return labels
    linked = core[a] & core[b]
    graph = csr_matrix((np.ones(int(linked.sum()), np.int8), (a[linked], b[linked])), shape=(n, n))
    _, component = connected_components(graph, directed=False)
    core_index = np.flatnonzero(core)
    lowest = np.full(component.max() + 1, n, dtype=np.int64)
    np.minimum.at(lowest, component[core_index], core_index)
    rank = np.empty(len(lowest), dtype=np.int64)
    rank[np.argsort(lowest, kind="stable")] = np.arange(len(lowest))
    labels[core] = rank[component[core]]
    unset = np.iinfo(np.int64).max
    border = np.full(n, unset, dtype=np.int64)
    for u, v in ((a, b), (b, a)):
        reach = ~core[u] & core[v]
        np.minimum.at(border, u[reach], labels[v[reach]])
    joined = border != unset
    labels[joined] = border[joined]
    return labels


def _relabel_by_size(clusters: np.ndarray, min_size: int) -> np.ndarray:
    """Cluster ids (-1 noise) -> 1..K by decreasing size (ties: lower id first); noise and
    clusters under min_size -> 0."""
    out = np.zeros(len(clusters), dtype=np.int64)
    valid = clusters >= 0
    if not valid.any():
        return out
    sizes = np.bincount(clusters[valid])
    kept = [k for k in np.argsort(-sizes, kind="stable") if sizes[k] >= min_size]
    new_id = np.zeros(len(sizes), dtype=np.int64)
    new_id[kept] = np.arange(1, len(kept) + 1)
    out[valid] = new_id[clusters[valid]]
    return out


def _propagate(source: np.ndarray, labels: np.ndarray, query: np.ndarray) -> np.ndarray:
    """labels (S,) of source (S, 3) -> (Q,) labels of query (Q, 3) by nearest source point
    (scipy's k-d tree, on every core and without the GIL: open3d's k-NN held it ~180 ms for
    a 300 k-point cloud)."""
    _, index = cKDTree(np.asarray(source, dtype=np.float64)).query(query, k=1, workers=-1)
    return labels[index]


def _voxel_means(points: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) -> voxel centroids (V, 3) float64 and inverse (N,) int64: each point's voxel."""
    grid = np.floor(points.astype(np.float64) / voxel_size).astype(np.int64)
    if not len(grid):
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    grid -= grid.min(axis=0)
    keys = np.ravel_multi_index(grid.T, tuple(grid.max(axis=0) + 1))
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    centres = np.stack([np.bincount(inverse, points[:, a], len(counts)) for a in range(3)], 1)
    return centres / counts[:, None], inverse
