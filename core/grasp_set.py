"""The grasp set: N 6-DoF parallel-jaw grasps in graspnetAPI's GraspGroup array layout.

Row layout (17 float32 columns, docs/CONVENTIONS.md "Frames and the grasp array"):
    [score, width, height, depth, R (9, row-major), translation (3), object_id]
object_id is -1 when unknown. ``save_npy`` writes exactly ``np.save`` of that array, so
graspnetAPI's ``GraspGroup().from_npy`` reads graspd's files and vice versa.
Every operation returns a new set; none changes its input.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence

import numpy as np

from graspd.core.files import atomic_output
from graspd.core.transforms import transform_points

GRASP_ARRAY_LEN = 17
SCORE, WIDTH, HEIGHT, DEPTH = 0, 1, 2, 3
ROTATION = slice(4, 13)
TRANSLATION = slice(13, 16)
OBJECT_ID = 16

NMS_TRANSLATION_THRESH = 0.03  # metres, graspnetAPI eval
NMS_ROTATION_THRESH = np.deg2rad(30.0)  # radians, graspnetAPI eval
_NMS_BLOCK = 256  # with a collision check to ask (nms accept), 256 beat 128 and 512
# (docs/results/journal/2026-12-23-speed-seventh-pass.md)
SCALE_SMALL_MAX = 0.04  # metres, Ma et al. (Scale-Balanced-Grasp): small < 0.04
SCALE_LARGE_MIN = 0.07  # metres, Ma et al.: medium [0.04, 0.07), large >= 0.07
WIDTH_CLASSES = ("small", "medium", "large")


class GraspSet:
    """An immutable-by-convention (N, 17) float32 grasp array with named views of its columns."""

    __slots__ = ("array",)

    def __init__(self, array: np.ndarray | None = None) -> None:
        if array is None:
            array = np.zeros((0, GRASP_ARRAY_LEN), dtype=np.float32)
        array = np.asarray(array, dtype=np.float32)
        if array.ndim != 2 or array.shape[1] != GRASP_ARRAY_LEN:
            raise ValueError(f"grasp array must be (N, {GRASP_ARRAY_LEN}), got {array.shape}")
        self.array = np.ascontiguousarray(array)

    @classmethod
    def from_components(
        cls,
        translations: np.ndarray,
        rotations: np.ndarray,
        widths: np.ndarray | float,
        depths: np.ndarray | float,
        scores: np.ndarray | float = 1.0,
        heights: np.ndarray | float = 0.02,
        object_ids: np.ndarray | int = -1,
    ) -> GraspSet:
        """translations: (N, 3); rotations: (N, 3, 3); the rest (N,) or scalars."""
        t = np.asarray(translations, dtype=np.float32).reshape(-1, 3)
        n = len(t)
        r = np.asarray(rotations, dtype=np.float32).reshape(n, 9)
        out = np.empty((n, GRASP_ARRAY_LEN), dtype=np.float32)
        out[:, SCORE] = scores
        out[:, WIDTH] = widths
        out[:, HEIGHT] = heights
        out[:, DEPTH] = depths
        out[:, ROTATION] = r
        out[:, TRANSLATION] = t
        out[:, OBJECT_ID] = object_ids
        return cls(out)

    @classmethod
    def from_npy(cls, path: str | os.PathLike) -> GraspSet:
        return cls(np.load(path, allow_pickle=False))

    @classmethod
    def concatenate(cls, sets: Sequence[GraspSet]) -> GraspSet:
        if not sets:
            return cls()
        return cls(np.concatenate([s.array for s in sets], axis=0))

    def save_npy(self, path: str | os.PathLike) -> None:
        with atomic_output(path) as tmp:
            np.save(tmp, self.array)

    # -- columns -------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.array)

    def __getitem__(self, index: int | slice | np.ndarray) -> GraspSet:
        rows = self.array[index]
        return GraspSet(rows[None] if rows.ndim == 1 else rows)

    def __repr__(self) -> str:
        return f"GraspSet(n={len(self)})"

    @property
    def scores(self) -> np.ndarray:
        return self.array[:, SCORE]

    @property
    def widths(self) -> np.ndarray:
        return self.array[:, WIDTH]

    @property
    def heights(self) -> np.ndarray:
        return self.array[:, HEIGHT]

    @property
    def depths(self) -> np.ndarray:
        return self.array[:, DEPTH]

    @property
    def rotations(self) -> np.ndarray:
        """(N, 3, 3): columns approach (x), closing (y), height (z) axes."""
        return self.array[:, ROTATION].reshape(-1, 3, 3)

    @property
    def translations(self) -> np.ndarray:
        return self.array[:, TRANSLATION]

    @property
    def object_ids(self) -> np.ndarray:
        return self.array[:, OBJECT_ID].astype(np.int64)

    @property
    def approaches(self) -> np.ndarray:
        return self.rotations[:, :, 0]

    @property
    def closing_axes(self) -> np.ndarray:
        return self.rotations[:, :, 1]

    @property
    def contact_points(self) -> np.ndarray:
        """(N, 3) float64 centres of the contact lines, translation + depth * approach: where
        graspnetAPI's evaluation closes the fingers."""
        approaches = self.approaches.astype(np.float64)
        return self.translations.astype(np.float64) + self.depths.astype(np.float64)[:, None] * approaches

    @property
    def poses(self) -> np.ndarray:
        """(N, 4, 4) float32 homogeneous grasp-to-reference transforms."""
        poses = np.zeros((len(self), 4, 4), dtype=np.float32)
        poses[:, :3, :3] = self.rotations
        poses[:, :3, 3] = self.translations
        poses[:, 3, 3] = 1.0
        return poses

    @property
    def quaternions_xyzw(self) -> np.ndarray:
        """(N, 4) float32 unit quaternions (x, y, z, w), as ROS and pybullet order them."""
        return rotation_to_quaternion_xyzw(self.rotations)

    # -- operations ----------------------------------------------------------------------
    def with_scores(self, scores: np.ndarray) -> GraspSet:
        return self._with_column(SCORE, scores)

    def with_widths(self, widths: np.ndarray) -> GraspSet:
        return self._with_column(WIDTH, widths)

    def _with_column(self, column: int, values: np.ndarray) -> GraspSet:
        out = self.array.copy()
        out[:, column] = values
        return GraspSet(out)

    def transformed(self, T: np.ndarray) -> GraspSet:
        """Apply a 4x4 rigid transform T (new frame <- current frame) to every grasp."""
        T = np.asarray(T, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"transform must be 4x4, got {T.shape}")
        out = self.array.copy()
        rot = T[:3, :3] @ self.rotations.astype(np.float64)
        out[:, ROTATION] = rot.reshape(-1, 9)
        out[:, TRANSLATION] = transform_points(T, self.translations.astype(np.float64))
        return GraspSet(out)

    def sorted_by_score(self, descending: bool = True) -> GraspSet:
        order = np.argsort(self.scores, kind="stable")
        return self[order[::-1] if descending else order]

    def top_k(self, k: int) -> GraspSet:
        """The k highest-scoring grasps, best first."""
        return self.sorted_by_score()[: max(int(k), 0)]

    def nms(
        self,
        translation_thresh: float = NMS_TRANSLATION_THRESH,
        rotation_thresh: float = NMS_ROTATION_THRESH,
        accept: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> GraspSet:
        """Greedy grasp NMS (graspnetAPI): best first, drop a grasp within both thresholds
        (translation distance < t and rotation angle < r, radians) of a kept one. With
        ``accept`` (rows of this set -> bool per row), the NMS of the accepted grasps alone,
        asking ``accept`` only about grasps no kept one suppresses (``nms_keep_indices``)."""
        return self[nms_keep_indices(self.translations, self.rotations, self.scores,
                                     translation_thresh, rotation_thresh, accept)]


def nms_keep_indices(
    translations: np.ndarray,
    rotations: np.ndarray,
    scores: np.ndarray,
    translation_thresh: float,
    rotation_thresh: float,
    accept: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """Indices kept by greedy grasp NMS, in descending score order.

    translations: (N, 3); rotations: (N, 3, 3); scores: (N,).
    Blocks of _NMS_BLOCK candidates are first tested against everything kept so far with
    one matrix product, then resolved greedily inside the block, so memory stays O(N * B).
    accept: indices (K,) -> (K,) bool; the result is then exactly the NMS of the accepted
    candidates, but ``accept`` is asked only about those that no kept grasp suppresses, a
    block at a time: the detector's collision check, which most candidates need not pay for
    once the best grasps are kept (docs/results/journal/2026-12-23-speed-seventh-pass.md).
    """
    order = np.argsort(-scores, kind="stable")
    t = translations[order].astype(np.float32)
    r = rotations[order].reshape(-1, 9).astype(np.float32)
    # Rotation angle < thresh  <=>  trace(R1^T R2) > 1 + 2 cos(thresh).
    trace_min = 1.0 + 2.0 * np.cos(rotation_thresh)
    t_sq = translation_thresh**2
    kept: list[int] = []
    for start in range(0, len(order), _NMS_BLOCK):
        block = slice(start, min(start + _NMS_BLOCK, len(order)))
        alive = np.ones(block.stop - block.start, dtype=bool)
        if kept:
            kt, kr = t[kept], r[kept]
            near = _squared_distances(kt, t[block]) < t_sq
            near &= (kr @ r[block].T) > trace_min
            alive &= ~near.any(axis=0)
        if accept is not None and alive.any():
            asked = np.flatnonzero(alive)
            alive[asked] = np.asarray(accept(order[block.start + asked]), dtype=bool)
        bt, br = t[block], r[block]
        within = (_squared_distances(bt, bt) < t_sq) & ((br @ br.T) > trace_min)
        for i in np.flatnonzero(alive):
            if alive[i]:
                kept.append(block.start + i)
                alive[i + 1:] &= ~within[i, i + 1:]
    return order[np.asarray(kept, dtype=np.int64)]


def _squared_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a * a).sum(1)[:, None] - 2.0 * (a @ b.T) + (b * b).sum(1)[None, :]


def rotation_to_quaternion_xyzw(rotations: np.ndarray, dtype: type = np.float32) -> np.ndarray:
    """(N, 3, 3) rotation matrices -> (N, 4) quaternions (x, y, z, w), w >= 0, computed in
    float64 and returned as ``dtype`` (float64 for poses, which carry metres far from 0)."""
    m = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    # Shepperd's method: pick the largest of (w, x, y, z) for numerical stability.
    tr = np.trace(m, axis1=1, axis2=2)
    diag = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    pick = diag.argmax(axis=1)
    q = np.empty((len(m), 4))
    for k in range(4):
        sel = pick == k
        if not sel.any():
            continue
        s = m[sel]
        if k == 0:
            w = np.sqrt(1.0 + tr[sel]) / 2.0
            q[sel] = np.stack([(s[:, 2, 1] - s[:, 1, 2]) / (4 * w),
                               (s[:, 0, 2] - s[:, 2, 0]) / (4 * w),
                               (s[:, 1, 0] - s[:, 0, 1]) / (4 * w), w], axis=1)
        else:
            a, b, c = k - 1, k % 3, (k + 1) % 3
            v = np.sqrt(1.0 + s[:, a, a] - s[:, b, b] - s[:, c, c]) / 2.0
            comp = np.empty((sel.sum(), 4))
            comp[:, a] = v
            comp[:, b] = (s[:, b, a] + s[:, a, b]) / (4 * v)
            comp[:, c] = (s[:, c, a] + s[:, a, c]) / (4 * v)
            comp[:, 3] = (s[:, c, b] - s[:, b, c]) / (4 * v)
            q[sel] = comp
    q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
    return (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(dtype)


def quaternion_xyzw_to_rotation(quaternions: np.ndarray, dtype: type = np.float32) -> np.ndarray:
    """(N, 4) quaternions (x, y, z, w), any non-zero length -> (N, 3, 3) rotation matrices of
    ``dtype``, computed in float64."""
    q = np.asarray(quaternions, dtype=np.float64).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], axis=1).reshape(-1, 3, 3).astype(dtype)


def width_class_masks(widths: np.ndarray) -> dict[str, np.ndarray]:
    """Width class (Ma et al.) -> (N,) bool mask: small < 0.04 <= medium < 0.07 <= large, metres."""
    # float32 thresholds: the widths are float32, and float32(0.04) < 0.04 would bin 0.04 as small.
    w = np.asarray(widths, dtype=np.float32)
    small, large = np.float32(SCALE_SMALL_MAX), np.float32(SCALE_LARGE_MIN)
    return {"small": w < small, "medium": (w >= small) & (w < large), "large": w >= large}
