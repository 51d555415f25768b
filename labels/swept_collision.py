"""Swept-volume gripper collision for dense grasp bins, by orthographic ray-cast maps.

The gripper (two finger boxes and the palm slab of GripperSpec) travels along its approach
x from a pre-grasp pose outside the target's bounding sphere (plus approach_distance) to
the grasp pose; it collides when that swept volume meets an obstacle's surface. The swept
volume of a box moving along +x is its (y, z) footprint times (x_start, front face), so one
map of the first surface along x per grasp frame (view, angle), min-filtered over a finger's
footprint, answers every label point and depth with 12 look-ups (two fingers and the palm
tiles). The same code checks an object against itself (annotation) and against the other
objects and the table of a scene (scene labels).
"""

from __future__ import annotations

import numpy as np

from graspd.core.discretisation import DEPTHS, NUM_ANGLES, NUM_VIEWS, bin_rotations
from graspd.core.gripper import GripperSpec
from graspd.labels.object_mesh import ObjectMesh


class SweptVolumeMaps:
    """First-surface maps of ``obstacles`` around a target sphere, per grasp frame.

    The map of a frame R holds, for each pixel (y, z) of the plane orthogonal to the
    approach x, the smallest x at which a ray through the pixel centre meets a surface
    (inf where none), then min-filtered over a finger's footprint (finger_width x height).
    A gripper box with front face at x = f and that footprint sweeps through an obstacle iff
    the filtered value at the box's pixel is < f. Rays are one pixel apart, so a surface
    edge can hide up to half a pixel inside a footprint: every box is grown by half a pixel
    (the margin) on each side and in front, and footprints are snapped outwards to whole
    pixels. The check is thus conservative by 0.5 to 1.5 pixels, and misses only features
    thinner than a pixel.

    obstacles: meshes in the target's frame; centre (3,), radius: the target's bounding
    sphere, which all label points lie in.
    """

    def __init__(self, obstacles: ObjectMesh, centre: np.ndarray, radius: float,
                 gripper: GripperSpec, resolution: float) -> None:
        g, s = gripper, resolution
        self.obstacles, self.gripper, self.pixel = obstacles, g, s
        self.margin = s / 2  # see the class doc
        self.centre = np.asarray(centre, dtype=np.float64)
        self.x_start, self.y_max, self.z_max = self._extent(radius, g, s)
        self.ny = int(np.ceil(2 * self.y_max / s))
        self.nz = int(np.ceil(2 * self.z_max / s))
        self.tile = g.finger_width + 2 * self.margin  # y extent of one grown finger
        self.ky = int(np.floor(self.tile / s)) + 1
        self.kz = int(np.floor((g.height + 2 * self.margin) / s)) + 1
        iy, iz = np.meshgrid(np.arange(self.ny), np.arange(self.nz), indexing="ij")
        self._pixel_yz = np.stack([-self.y_max + (iy + 0.5) * s, -self.z_max + (iz + 0.5) * s],
                                  axis=-1).reshape(-1, 2).astype(np.float32)
        # Tiles of one grown finger cover the grown palm (outer width <= max_width + 2 fingers).
        outer = g.max_width + 2 * g.finger_width + 2 * self.margin
        self.num_tiles = int(np.ceil(outer / self.tile - 1e-9))

    @staticmethod
    def _extent(radius: float, gripper: GripperSpec, resolution: float) -> tuple[float, float, float]:
        """Ray start x and the half sizes in y and z of the maps: every grown finger fits."""
        y_max = radius + gripper.max_width / 2 + gripper.finger_width + 3 * resolution
        z_max = radius + gripper.height / 2 + 3 * resolution
        return corridor_start(radius, gripper), y_max, z_max

    @classmethod
    def reach(cls, radius: float, gripper: GripperSpec, resolution: float) -> float:
        """Distance from the sphere centre beyond which no map ray or gripper goes."""
        return float(np.linalg.norm(cls._extent(radius, gripper, resolution)))

    def local_points(self, points: np.ndarray, rotations: np.ndarray) -> np.ndarray:
        """points (P, 3) -> (F1, F2, P, 3) coordinates in each frame of rotations (F1, F2, 3, 3),
        relative to the sphere centre."""
        return np.einsum("pk,vakj->vapj", points - self.centre, rotations, optimize=True)

    def footprint_min_front(self, rotations: np.ndarray) -> np.ndarray:
        """(F1, F2, ny, nz) float32: min over the finger footprint starting at each pixel."""
        n_v, n_a = rotations.shape[:2]
        r = rotations.reshape(-1, 3, 3).astype(np.float32)
        # Ray origins: x = x_start, (y, z) = pixel centre, in each frame; direction +x.
        yz = self._pixel_yz
        origins = (self.x_start * r[:, None, :, 0] + yz[None, :, 0:1] * r[:, None, :, 1]
                   + yz[None, :, 1:2] * r[:, None, :, 2] + self.centre.astype(np.float32))
        directions = np.broadcast_to(r[:, None, :, 0], origins.shape)
        t_hit, _ = self.obstacles.cast_rays(origins.reshape(-1, 3), directions.reshape(-1, 3))
        front = (self.x_start + t_hit).reshape(n_v * n_a, self.ny, self.nz)
        front = _sliding_min(_sliding_min(front, self.ky, axis=1), self.kz, axis=2)
        return front.reshape(n_v, n_a, self.ny, self.nz)

    def collides(self, front: np.ndarray, local: np.ndarray, depth: float,
                 width: np.ndarray) -> np.ndarray:
        """Swept-volume collision of the gripper at each label point for one depth.

        front: (F1, F2, ny, nz) from footprint_min_front; local: (F1, F2, P, 3) from
        local_points; width: (F1, F2, P) opening. Returns (F1, F2, P) bool.
        """
        g, s, m = self.gripper, self.pixel, self.margin
        n_v, n_a = width.shape[:2]
        x, y, z = local[..., 0], local[..., 1], local[..., 2]
        left = y - width / 2 - g.finger_width - m  # lower y edge of the grown left finger
        right = y + width / 2 - m  # lower y edge of the grown right finger
        tiles = left[..., None] + self.tile * np.arange(self.num_tiles)
        tiles = np.minimum(tiles, right[..., None])  # the last tile is the right finger
        iy = np.clip(np.floor((tiles + self.y_max) / s).astype(np.int64), 0, self.ny - 1)
        iz = np.clip(np.floor((z - g.height / 2 - m + self.z_max) / s).astype(np.int64), 0, self.nz - 1)
        frame = np.arange(n_v * n_a).reshape(n_v, n_a, 1, 1)
        flat = (frame * self.ny + iy) * self.nz + iz[..., None]
        tile_front = front.reshape(-1)[flat]  # (F1, F2, P, tiles)
        fingers = np.minimum(tile_front[..., 0], tile_front[..., -1])
        palm = tile_front.min(axis=-1)
        return (fingers < x + depth + m) | (palm < x - g.depth_base + m)


def swept_collisions(maps: SweptVolumeMaps, points: np.ndarray, widths: np.ndarray,
                     needed: np.ndarray, frames_per_chunk: int = 120) -> np.ndarray:
    """Collision of every needed grasp bin against the maps' obstacles.

    points: (P, 3) label points in the target frame; widths: (P, V, A, D) float32 openings;
    needed: (P, V, A, D) bool, the bins to check. Frames (view, angle) with no needed bin
    are not ray-cast. Returns (P, V, A, D) bool, True = collision; bins not needed are True,
    so that "unchecked" never reads as "free".
    """
    rotations = bin_rotations().reshape(-1, 3, 3)
    n_p = len(points)
    widths = widths.reshape(n_p, NUM_VIEWS * NUM_ANGLES, len(DEPTHS))
    needed_flat = needed.reshape(n_p, NUM_VIEWS * NUM_ANGLES, len(DEPTHS))
    out = np.ones_like(needed_flat)
    frames = np.flatnonzero(needed_flat.any(axis=(0, 2)))
    for start in range(0, len(frames), frames_per_chunk):
        chunk = frames[start:start + frames_per_chunk]
        rot = rotations[chunk][:, None]  # (F, 1, 3, 3)
        front = maps.footprint_min_front(rot)
        local = maps.local_points(points, rot)
        for k, depth in enumerate(DEPTHS):
            w = widths[:, chunk, k].T[:, None, :]  # (F, 1, P)
            out[:, chunk, k] = maps.collides(front, local, depth, w)[:, 0, :].T
    out |= ~needed_flat
    return out.reshape(needed.shape)


def _sliding_min(a: np.ndarray, k: int, axis: int) -> np.ndarray:
    """Minimum over the window [i, i + k) along axis, same shape (inf past the end)."""
    pad = [(0, 0)] * a.ndim
    pad[axis] = (0, k - 1)
    padded = np.pad(a, pad, constant_values=np.inf)
    n = a.shape[axis]
    window = [slice(None)] * a.ndim
    window[axis] = slice(0, n)
    out = padded[tuple(window)].copy()
    for offset in range(1, k):
        window[axis] = slice(offset, offset + n)
        np.minimum(out, padded[tuple(window)], out=out)
    return out


def corridor_start(radius: float, gripper: GripperSpec) -> float:
    """Local x (relative to the target's sphere centre) where every approach starts."""
    return -(radius + gripper.approach_distance)


def half_space_collisions(normal: np.ndarray, offset: float, centre: np.ndarray, radius: float,
                          gripper: GripperSpec, points: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """Swept gripper reaching into the half-space {q : normal . q < offset} (a table top).

    normal (3,) unit and offset in the target's frame; points (P, 3) label points; widths
    (P, V, A, D). The swept gripper lies in the box x in [corridor start, depth], |y| <= w/2 +
    finger_width, |z| <= height/2 of each grasp frame, and every corner of that box is a
    corner of a swept finger, so the lowest point along ``normal`` is the box's lowest
    corner: exact, no ray casting. Returns (P, V, A, D) bool.
    """
    g = gripper
    rotations = bin_rotations().astype(np.float64)  # (V, A, 3, 3)
    normal = np.asarray(normal, dtype=np.float64)
    u = np.einsum("i,vaij->vaj", normal, rotations)  # the normal in each bin frame
    x_point = np.einsum("pk,vak->pva", points - centre, rotations[..., 0])  # (P, V, A)
    x_lo = (corridor_start(radius, g) - x_point)[..., None]  # corridor start relative to the point
    x_hi = np.asarray(DEPTHS)[None, None, None, :]
    ux = u[None, :, :, 0, None]
    lowest_x = np.minimum(ux * x_lo, ux * x_hi)
    lowest_y = -np.abs(u[None, :, :, 1, None]) * (widths / 2 + g.finger_width)
    lowest_z = -np.abs(u[None, :, :, 2, None]) * (g.height / 2)
    height = (points @ normal)[:, None, None, None] + lowest_x + lowest_y + lowest_z
    return height < offset
