"""Object segments of a detection: what the server's segmenter found, one summary per instance.

A robot that picks an object wants more than the grasps: where each segmented object's
observed points lie (their centroid and box), so that it can prefer a grasp through the
middle of a heavy object, or pick one object by its place. The server fills these when a
request sets ``return_objects``; every grasp's ``object_id`` then names one of them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graspd.core.transforms import transform_points


@dataclass(frozen=True, eq=False)
class Segment:
    """One instance: id (> 0, the grasps' object_id), how many observed points it holds, and
    their centroid and axis-aligned box corners, (3,) float64 metres in the response's frame."""

    id: int
    num_points: int
    centroid: np.ndarray
    min_corner: np.ndarray
    max_corner: np.ndarray

    @property
    def extent(self) -> np.ndarray:
        """(3,) the box's edge lengths, metres."""
        return self.max_corner - self.min_corner


def summarize_segments(points: np.ndarray, instance: np.ndarray,
                       T: np.ndarray | None = None) -> tuple[Segment, ...]:
    """The segments of ``points`` (N, 3) labelled by ``instance`` (N,) ints, 0 = background,
    in id order; with ``T`` (4, 4), of the points moved by it (a box is not a rigid body's)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if T is not None:
        T = np.asarray(T, dtype=np.float64)
        points = transform_points(T, points)
    instance = np.asarray(instance).reshape(-1)
    if len(instance) != len(points):
        raise ValueError(f"instance labels {len(instance)} for {len(points)} points")
    ids, inverse, counts = np.unique(instance, return_inverse=True, return_counts=True)
    sums = np.zeros((len(ids), 3))
    np.add.at(sums, inverse, points)
    lows = np.full((len(ids), 3), np.inf)
    highs = np.full((len(ids), 3), -np.inf)
    np.minimum.at(lows, inverse, points)
    np.maximum.at(highs, inverse, points)
    return tuple(Segment(int(i), int(n), sums[k] / n, lows[k], highs[k])
                 for k, (i, n) in enumerate(zip(ids, counts, strict=True)) if i > 0)
