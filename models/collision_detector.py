"""Model-free collision detection against the observed scene cloud (GSNet's detector, in torch).

The scene is voxel-downsampled (each occupied voxel -> the mean of its points), so counts
measure occupied voxels. In each grasp's frame (x approach, y closing, z height; depth d,
width w, height h) the gripper is four boxes, all with |z| < h/2:
    left / right finger:  d - L < x < d,                 w/2 < |y| < w/2 + fw
    bottom (palm):        d - L - fw < x <= d - L,       |y| < w/2 + fw
    shifting (approach):  d - L - fw - a < x <= d - L - fw, |y| < w/2 + fw
with L = finger_length, fw = finger_width, a = approach distance (the space the hand sweeps
when it moves in). A grasp collides when (points in the boxes) / (box volume / voxel^3) >
collision_thresh: the fraction of the gripper volume the scene occupies. It is empty when
(points between the fingers: d - L < x < d, |y| <= w/2) / (h L w / voxel^3) < empty_thresh.

Speed: only voxels inside the box around a chunk's crop spheres take part (a table top is
mostly far from the grasps); grasps go in spatially split chunks; per chunk only points within the sphere
around each grasp's outer box (a conservative crop, one matrix product) are transformed and
tested, and counts are bincounts over the (grasp, point) pairs, so memory stays O(chunk x
points) and no loop runs per grasp.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import torch

from graspd.core.grasp_set import DEPTH, HEIGHT, ROTATION, TRANSLATION, WIDTH, GraspSet
from graspd.core.gripper import GRASPNET_GRIPPER, GripperSpec

COLLISION_VOXEL_SIZE = 0.01  # metres, GSNet ModelFreeCollisionDetector (coarser than the network's)
DENSE_CELLS_PER_POINT = 16  # voxel_downsample counts per cell up to this grid size per point
GSNET_COLLISION_THRESH = 0.01  # occupied fraction of the gripper, GSNet (docs/CONVENTIONS.md "Network")
# Any occupied voxel in the gripper is a collision: chosen on the validation split data/val
# (seen objects, other scenes; never the test splits) against GSNet's 0.01
# (docs/results/journal/2026-12-16-longer-training-2240-steps.md, "Collision threshold").
COLLISION_THRESH = 0.0
EMPTY_THRESH = 0.01  # occupied fraction of the closing region, GSNet
# (grasp, voxel) distances per chunk of grasps: 16 MB of float32, so that a 640 x 480 frame's
# grasps run in one pass (faster than small chunks, the same results:
# docs/results/journal/2026-12-17-speed-second-pass.md).
CHUNK_PAIRS = 1 << 22
_CROP_SLACK = 1e-3  # metres added to the crop radius: the |t|^2 - 2 t.p + |p|^2 form rounds


@dataclass(frozen=True)
class CollisionConfig:
    """Model-free collision settings; finger_width, finger_length and approach_distance come
    from the gripper (GSNet's values in GRASPNET_GRIPPER); the grasp's own width, depth and
    height come from the GraspSet."""

    gripper: GripperSpec = field(default_factory=lambda: GRASPNET_GRIPPER)
    voxel_size: float = COLLISION_VOXEL_SIZE
    collision_thresh: float = COLLISION_THRESH
    empty_thresh: float = EMPTY_THRESH
    chunk_pairs: int = CHUNK_PAIRS

    def __post_init__(self) -> None:
        if not self.voxel_size > 0:
            raise ValueError(f"voxel_size must be > 0, got {self.voxel_size}")
        for name in ("collision_thresh", "empty_thresh"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.chunk_pairs < 1:
            raise ValueError(f"chunk_pairs must be >= 1, got {self.chunk_pairs}")

    @property
    def approach_distance(self) -> float:
        # GSNet never lets the swept box be thinner than a finger.
        return max(self.gripper.approach_distance, self.gripper.finger_width)


class CollisionResult(NamedTuple):
    """collision, empty: (K,) bool numpy; iou: (K,) float32 occupied fraction of the gripper."""

    collision: np.ndarray
    empty: np.ndarray
    iou: np.ndarray


def voxel_downsample(points: torch.Tensor, voxel_size: float) -> torch.Tensor:
    """Mean point of every occupied voxel (voxels are floor(p / voxel_size) cells).

    points: (N, 3) float. Returns: (V, 3) same dtype, V <= N, in voxel-key order.
    """
    if len(points) == 0:
        return points.reshape(0, 3)
    cells = torch.floor(points / voxel_size).to(torch.int64)
    cells -= cells.amin(dim=0)
    extent = cells.amax(dim=0) + 1
    keys = (cells[:, 0] * extent[1] + cells[:, 1]) * extent[2] + cells[:, 2]
    inverse, counts = _voxel_groups(keys, int(extent.prod()))
    sums = torch.zeros(len(counts), 3, dtype=points.dtype, device=points.device)
    sums.scatter_add_(0, inverse[:, None].expand(-1, 3), points)  # 1.6x index_add_'s speed, same sums
    return sums / counts[:, None].to(points.dtype)


def _voxel_groups(keys: torch.Tensor, num_cells: int) -> tuple[torch.Tensor, torch.Tensor]:
    """torch.unique(keys, return_inverse, return_counts) minus the unique values: the rank of
    each key among the distinct keys, in key order, and each distinct key's count.

    Keys in [0, num_cells): while the grid is at most DENSE_CELLS_PER_POINT cells a point, a
    count per cell (bincount) finds them without unique's sort of every point, the collision
    stage's largest cost before (docs/results/journal/2026-12-17-speed-first-pass.md); same
    result either way.
    """
    if num_cells > DENSE_CELLS_PER_POINT * len(keys):
        _, inverse, counts = torch.unique(keys, return_inverse=True, return_counts=True)
        return inverse, counts
    per_cell = torch.bincount(keys, minlength=num_cells)
    occupied = per_cell > 0
    rank = torch.cumsum(occupied, dim=0) - 1
    return rank.index_select(0, keys), per_cell[occupied]


class ModelFreeCollisionDetector:
    """Collision and emptiness of grasps against one scene cloud (module docstring).

    scene_points: (N, 3) float array or tensor, the grasps' frame, metres. The voxelised cloud
    is kept on ``device`` (default: the tensor's device, else CPU).
    """

    def __init__(
        self, scene_points: np.ndarray | torch.Tensor, config: CollisionConfig | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        self.config = CollisionConfig() if config is None else config
        if device is None:
            device = scene_points.device if isinstance(scene_points, torch.Tensor) else "cpu"
        pts = torch.as_tensor(scene_points, dtype=torch.float32, device=device)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"scene_points must be (N, 3), got {tuple(pts.shape)}")
        self.device = pts.device
        self.points = voxel_downsample(pts, self.config.voxel_size)  # (V, 3) float32
        self._sq_norms = (self.points * self.points).sum(dim=1)

    def detect(self, grasps: GraspSet) -> CollisionResult:
        """Test every grasp of ``grasps`` (K grasps, same frame as the scene) -> ``CollisionResult``."""
        arr = torch.as_tensor(grasps.array, device=self.device)
        K = len(arr)
        iou = torch.zeros(K, device=self.device)
        inner_fraction = torch.zeros(K, device=self.device)
        centre, reach = self._crop_spheres(arr)
        for rows, points, sq_norms in self._chunks(centre, reach):
            iou[rows], inner_fraction[rows] = self._chunk(arr[rows], centre[rows], reach[rows], points,
                                                          sq_norms)
        collision = iou > self.config.collision_thresh
        empty = inner_fraction < self.config.empty_thresh
        return CollisionResult(collision.cpu().numpy(), empty.cpu().numpy(), iou.cpu().numpy())

    def _crop_spheres(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """rows (K, 17) -> centre (K, 3), reach (K,): a point outside the sphere around the
        gripper's outer box cannot be in any of its boxes. Centred on the box, it holds a third
        of the pairs a sphere around the grasp point does."""
        g = self.config.gripper
        t, approach = rows[:, TRANSLATION], rows[:, ROTATION].reshape(-1, 9)[:, 0::3]
        d = rows[:, DEPTH]
        back = d - g.finger_length - g.finger_width - self.config.approach_distance
        centre = t + ((back + d) / 2)[:, None] * approach
        reach = torch.sqrt(((d - back) / 2) ** 2 + (rows[:, WIDTH] / 2 + g.finger_width) ** 2
                           + (rows[:, HEIGHT] / 2) ** 2) + _CROP_SLACK
        return centre, reach

    def _chunks(self, centre: torch.Tensor, reach: torch.Tensor):
        """(grasp rows, the voxels near them, their squared norms), at most about chunk_pairs
        (grasp, voxel) pairs each (but for a single grasp): every grasp at once when that fits
        (a table top), else as many slices along the widest spread of their centres as the
        pairs need, each with the voxels of its own crop box: grasps spread over a wide scene
        (a 64 x 48 m plane) then cost about chunk_pairs pairs, not every grasp every voxel."""
        pending = [(torch.arange(len(centre), device=self.device), self.points, self._sq_norms)]
        while pending:
            rows, points, sq_norms = pending.pop()
            points, sq_norms = _near(centre[rows], reach[rows], points, sq_norms)  # within the parent's
            if len(rows) == 1 or len(rows) * len(points) <= self.config.chunk_pairs:
                yield rows, points, sq_norms
                continue
            axis = int((centre[rows].amax(0) - centre[rows].amin(0)).argmax())
            order = rows[torch.argsort(centre[rows, axis])]
            along = torch.argsort(points[:, axis])
            points, sq_norms = points[along], sq_norms[along]
            coordinate = points[:, axis].contiguous()
            slices = min(len(rows), -(-len(rows) * len(points) // self.config.chunk_pairs))
            for part in torch.tensor_split(order, slices):  # each part's voxels: one sorted slice
                lo, hi = centre[part, axis] - reach[part], centre[part, axis] + reach[part]
                first = int(torch.searchsorted(coordinate, lo.min()))
                last = int(torch.searchsorted(coordinate, hi.max(), right=True))
                pending.append((part, points[first:last], sq_norms[first:last]))

    def _chunk(self, rows: torch.Tensor, centre: torch.Tensor, reach: torch.Tensor, points: torch.Tensor,
               sq_norms: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """rows: (C, 17) grasp arrays with their crop spheres, points (V, 3) -> (gripper
        occupancy fraction, closing-region fraction), (C,) each."""
        cfg, g = self.config, self.config.gripper
        L, fw, a, v3 = g.finger_length, g.finger_width, cfg.approach_distance, cfg.voxel_size**3
        C = len(rows)
        t, R = rows[:, TRANSLATION], rows[:, ROTATION].reshape(C, 9)
        w, h, d = rows[:, WIDTH], rows[:, HEIGHT], rows[:, DEPTH]
        half_w, half_h, back = w / 2, h / 2, d - L - fw - a

        sq_dist = torch.addmm(sq_norms[None, :], centre, points.T, alpha=-2.0)
        sq_dist += (centre * centre).sum(1)[:, None]
        gi, pi = torch.nonzero(sq_dist <= reach[:, None] ** 2, as_tuple=True)

        rel = points.index_select(0, pi) - t.index_select(0, gi)  # (P, 3)
        Rg = R.index_select(0, gi)  # rows of R flattened: column j is Rg[:, j::3]
        x = (rel * Rg[:, 0::3]).sum(1)
        ay = (rel * Rg[:, 1::3]).sum(1).abs()
        az = (rel * Rg[:, 2::3]).sum(1).abs()
        hw, dg = half_w.index_select(0, gi), d.index_select(0, gi)
        in_height = az < half_h.index_select(0, gi)
        in_fingers_x = (x > dg - L) & (x < dg)
        between = ay <= hw
        # Union of the four boxes = the outer box minus the open space between the fingers.
        outer = in_height & (ay < hw + fw) & (x < dg) & (x > back.index_select(0, gi))
        gripper_hits = torch.bincount(gi[outer & ~(between & in_fingers_x)], minlength=C)
        inner_hits = torch.bincount(gi[in_height & in_fingers_x & between], minlength=C)

        outer_w = w + 2 * fw
        volume = (2 * h * L * fw + h * outer_w * fw + h * outer_w * a) / v3  # in voxels
        inner_volume = (h * L * w / v3).clamp(min=1e-6)  # a zero-width grasp holds nothing: empty
        return gripper_hits / (volume + 1e-6), inner_hits / inner_volume


def _near(centre: torch.Tensor, reach: torch.Tensor, points: torch.Tensor,
          sq_norms: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The voxels (and their squared norms) inside the box around every crop sphere: the
    others meet no grasp, and on a table top they are most of the cloud."""
    if not len(centre):
        return points[:0], sq_norms[:0]
    lo = (centre - reach[:, None]).amin(0)
    hi = (centre + reach[:, None]).amax(0)
    keep = ((points >= lo) & (points <= hi)).all(1)
    return points[keep], sq_norms[keep]


def detect_collisions(
    grasps: GraspSet, scene_points: np.ndarray | torch.Tensor, config: CollisionConfig | None = None
) -> CollisionResult:
    """One-shot ``ModelFreeCollisionDetector(scene_points, config).detect(grasps)``."""
    return ModelFreeCollisionDetector(scene_points, config).detect(grasps)
