"""Two-finger force closure on a mesh: contacts by closing the fingers, then the minimal mu.

The test is dex-net's PointGraspMetrics3D.force_closure, as graspnetAPI evaluates grasps:
with contacts c1, c2 and surface normals n1, n2, the grasp is force-closure at friction mu
when the angle between each normal and the line c1-c2 is at most arctan(mu) (the sign of
the normal does not matter). The contacts lie on the closing axis, so the line c1-c2 is
that axis and the minimal mu is tan(max angle).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graspd.core.grasp_set import GraspSet
from graspd.labels.object_mesh import ObjectMesh

MU_EVAL = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)  # graspnetAPI eval friction list, docs/CONVENTIONS.md
MU_LABEL = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)  # label list, docs/CONVENTIONS.md "Training"
MIN_CONTACT_SEPARATION = 1e-4  # metres; both fingers on one point is no grasp (dex-net)


@dataclass(frozen=True)
class Contacts:
    """Where two closing fingers meet a mesh.

    valid: (N,) bool, both fingers met the surface before reaching the centre.
    offsets: (N, 2) float32, distance from the centre to the contact on the +y / -y side.
    normals: (N, 2, 3) float32 face normals at the two contacts (undefined where invalid).
    """

    valid: np.ndarray
    offsets: np.ndarray
    normals: np.ndarray


def close_fingers(mesh: ObjectMesh, centres: np.ndarray, closing_axes: np.ndarray,
                  opening: np.ndarray | float) -> Contacts:
    """Close two fingers from centre +- opening/2 along the closing axis (dex-net close_fingers).

    centres, closing_axes: (N, 3) in the mesh frame, axes unit length; opening: (N,) or scalar.
    Each finger travels from its open position to the centre and stops at the first surface.
    """
    centres = np.asarray(centres, dtype=np.float32).reshape(-1, 3)
    axes = np.asarray(closing_axes, dtype=np.float32).reshape(-1, 3)
    half = np.broadcast_to(np.asarray(opening, dtype=np.float32) / 2.0, (len(centres),))
    origins = np.concatenate([centres + half[:, None] * axes, centres - half[:, None] * axes])
    directions = np.concatenate([-axes, axes])
    t_hit, normals = mesh.cast_rays(origins, directions)
    t_hit = t_hit.reshape(2, -1).T
    offsets = half[:, None] - t_hit
    valid = (t_hit <= half[:, None]).all(axis=1)
    valid &= offsets.sum(axis=1) > MIN_CONTACT_SEPARATION
    return Contacts(valid, np.where(valid[:, None], offsets, 0.0).astype(np.float32),
                    normals.reshape(2, -1, 3).transpose(1, 0, 2))


def min_friction(contacts: Contacts, closing_axes: np.ndarray) -> np.ndarray:
    """Minimal friction coefficient for force closure, (N,) float32; inf where invalid."""
    axes = np.asarray(closing_axes, dtype=np.float32).reshape(-1, 1, 3)
    cos = np.abs((contacts.normals * axes).sum(-1)).min(axis=1)
    cos = np.clip(cos, 0.0, 1.0)
    with np.errstate(divide="ignore"):
        mu = np.sqrt(1.0 - cos**2) / cos  # tan(arccos(cos))
    return np.where(contacts.valid, mu, np.inf).astype(np.float32)


def quantise_friction(mu: np.ndarray, levels: tuple[float, ...]) -> np.ndarray:
    """Index + 1 of the smallest level >= mu, as uint8; 0 where no level suffices."""
    levels_arr = np.asarray(levels, dtype=np.float32)
    # A hair of tolerance so that an exact tan(angle) on a level is not pushed to the next.
    code = np.searchsorted(levels_arr, np.asarray(mu, dtype=np.float32) - 1e-6, side="left") + 1
    return np.where(code <= len(levels_arr), code, 0).astype(np.uint8)


def code_to_friction(code: np.ndarray, levels: tuple[float, ...]) -> np.ndarray:
    """Inverse of quantise_friction: float32 mu, 0 where the code is 0 (invalid)."""
    table = np.concatenate([[0.0], np.asarray(levels, dtype=np.float32)]).astype(np.float32)
    return table[np.asarray(code, dtype=np.int64)]


def grasp_friction(mesh: ObjectMesh, grasps: GraspSet,
                   levels: tuple[float, ...] = MU_EVAL) -> np.ndarray:
    """Minimal passing mu on ``levels`` for each grasp on one object, graspnetAPI's way.

    grasps: in the mesh frame. The contact line runs through translation + depth * approach
    along the closing axis, and the fingers close from the grasp's own width.
    Returns: (N,) float32 mu from levels, 0 where the grasp is not force-closure on any.
    """
    centres = grasps.translations + grasps.depths[:, None] * grasps.approaches
    contacts = close_fingers(mesh, centres, grasps.closing_axes, grasps.widths)
    code = quantise_friction(min_friction(contacts, grasps.closing_axes), levels)
    return code_to_friction(code, levels)
