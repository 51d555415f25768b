"""The least-squares plane through points, shared by the renderer's support plane
(client/render.py) and the fallback segmenter's RANSAC refit (models/segmentation.py)."""

from __future__ import annotations

import numpy as np


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """points (N, 3), N >= 3 -> (centroid (3,), axes (3, 3)): the rows are the principal
    directions, largest spread first, so axes[2] is the unit normal (its sign arbitrary: the
    callers orient it, each by its own rule)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    centre = points.mean(axis=0)
    spread = points - centre
    return centre, np.linalg.eigh(spread.T @ spread)[1][:, ::-1].T.copy()
