"""Pictures of grasps on a point cloud, as PNG, with numpy alone.

Hand-written because the client SDK must stay numpy + grpcio + protobuf (no open3d or
matplotlib on a robot controller) and open3d's renderer needs a display or EGL.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from graspd.core.files import write_bytes_atomic
from graspd.core.grasp_set import GraspSet
from graspd.core.gripper import GRASPNET_GRIPPER, GripperSpec
from graspd.core.plane import fit_plane
from graspd.core.transforms import transform_points

# Edges of the unit cube [0,1]^3 as vertex-index pairs, vertices numbered by bits (x, y, z).
_CUBE_EDGES = [(a, b) for a in range(8) for b in range(8) if a < b and bin(a ^ b).count("1") == 1]
_CUBE_CORNERS = np.array([[(i >> 0) & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=np.float64)
TAIL_LENGTH = 0.04  # drawn stem behind the palm, graspnetAPI's plot_gripper_pro_max


def gripper_segments(grasps: GraspSet, gripper: GripperSpec = GRASPNET_GRIPPER) -> np.ndarray:
    """Outline of each grasp's gripper (two fingers, palm, stem) as 3D segments.

    Returns: (N, S, 2, 3) float32 segment end points in the grasps' frame.
    """
    if not len(grasps):
        return np.zeros((0, 37, 2, 3), dtype=np.float32)
    edges, ends = [], np.array(_CUBE_EDGES)  # (12, 2) corner pairs
    for lo, hi in gripper.final_pose_boxes(grasps.widths, grasps.depths).values():
        corners = lo[:, None] + _CUBE_CORNERS[None] * (hi - lo)[:, None]  # (N, 8, 3)
        edges.append(corners[:, ends])  # (N, 12, 2, 3)
    back = -(gripper.depth_base + gripper.finger_width)
    tail = np.broadcast_to(np.array([[back, 0, 0], [back - TAIL_LENGTH, 0, 0]]), (len(grasps), 1, 2, 3))
    local = np.concatenate([*edges, tail], axis=1)  # (N, S, 2, 3)
    R, t = grasps.rotations.astype(np.float64), grasps.translations.astype(np.float64)
    return (np.einsum("nij,nskj->nski", R, local) + t[:, None, None, :]).astype(np.float32)


WORLD_UP = (0.0, 0.0, 1.0)
# From above, in front and to the side, in the frame of the cloud's supporting plane (x, y in
# it, z its normal towards the objects): camera- and world-frame clouds look alike.
DEFAULT_VIEW_DIRECTION = (0.6, -0.5, 0.8)


def look_at(eye: np.ndarray, target: np.ndarray, up: tuple[float, float, float] = WORLD_UP) -> np.ndarray:
    """4x4 world-to-camera transform of an OpenCV camera (x right, y down, z forward)."""
    forward = target - eye
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up))
    if np.linalg.norm(right) < 1e-6:
        right = np.cross(forward, np.array([0.0, 1.0, 0.0]))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    T = np.eye(4)
    T[:3, :3] = np.stack([right, down, forward])
    T[:3, 3] = -T[:3, :3] @ eye
    return T


def render_grasps(points: np.ndarray, grasps: GraspSet, path: str | Path | None = None,
                  gripper: GripperSpec = GRASPNET_GRIPPER, size: tuple[int, int] = (800, 600),
                  view_direction: tuple[float, float, float] = DEFAULT_VIEW_DIRECTION,
                  T_cam_world: np.ndarray | None = None) -> np.ndarray:
    """Draw a cloud (coloured by height above its supporting plane, depth-shaded) and grasps
    (coloured by rank, best green) into an image.

    points: (N, 3) in the grasps' frame. The camera looks at the cloud's centre along
    -view_direction unless T_cam_world (4x4, OpenCV convention) is given.
    Returns the (H, W, 3) uint8 image; writes a PNG when ``path`` is given.
    """
    width, height = size
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    segments = gripper_segments(grasps, gripper).astype(np.float64)
    scene = np.concatenate([points, segments.reshape(-1, 3)]) if len(points) else segments.reshape(-1, 3)
    plane = support_plane(points)
    if T_cam_world is None:
        centre = np.median(points, axis=0) if len(points) else scene.mean(axis=0)
        extent = np.linalg.norm(scene - centre, axis=1).max() if len(scene) else 1.0
        axes = np.eye(3) if plane is None else plane[1]
        direction = axes.T @ np.asarray(view_direction, dtype=np.float64)
        T_cam_world = look_at(centre + 3.0 * extent * direction / np.linalg.norm(direction), centre,
                              up=tuple(axes[2]))
        focal = 0.45 * min(width, height) * 3.0
    else:
        focal = 0.6 * width
    K = np.array([[focal, 0, width / 2], [0, focal, height / 2], [0, 0, 1]])
    image = np.full((height, width, 3), 255, dtype=np.uint8)
    _draw_points(image, points, height_colours(points, plane), T_cam_world, K)
    colours = rank_colours(len(grasps))
    # Worst first so the best grasp is drawn on top.
    for i in range(len(grasps))[::-1]:
        for a, b in segments[i]:
            _draw_line(image, a, b, T_cam_world, K, colours[i])
    if path is not None:
        write_png(path, image)
    return image


def _project(points: np.ndarray, T: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cam = transform_points(T, points)
    z = cam[:, 2]
    uv = (cam[:, :2] / np.maximum(z, 1e-6)[:, None]) * K[[0, 1], [0, 1]] + K[:2, 2]
    return uv, z


TABLE_COLOUR = np.array([200.0, 200.0, 205.0])  # the supporting plane: light grey
ON_PLANE_M = 0.005  # points this close to the plane are drawn as the plane
PLANE_REFITS = 3


def support_plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The plane a cloud's objects stand on: (a point on it, axes (3, 3)) whose rows are two
    in-plane directions and the unit normal towards the objects; None for fewer than 3 points.
    A least-squares fit, refit PLANE_REFITS times on the lower half of the points: the objects
    tilt a fit of them all."""
    support = points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) < 3:
        return None
    for _ in range(PLANE_REFITS):
        centre, axes = fit_plane(support)
        height = (points - centre) @ axes[2]
        if np.mean(height - np.median(height)) < 0:  # the objects add mass on their side of the table
            height, axes[2] = -height, -axes[2]
        axes[1] = np.cross(axes[2], axes[0])  # right-handed
        support = points[height <= np.median(height)]
    return support.mean(axis=0), axes


def height_colours(points: np.ndarray, plane: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
    """(N, 3) float colours: grey on the supporting plane (all grey without one), then yellow
    to red with the height above it, so the objects stand out from the table."""
    if plane is None:
        return np.tile(TABLE_COLOUR, (len(points), 1))
    origin, axes = plane
    height = (np.asarray(points, dtype=np.float64) - origin) @ axes[2]
    top = max(float(np.percentile(height, 99)), 2 * ON_PLANE_M)
    f = np.clip(height / top, 0.0, 1.0)[:, None]
    ramp = np.array([250.0, 200.0, 40.0]) * (1 - f) + np.array([200.0, 40.0, 60.0]) * f
    return np.where(height[:, None] < ON_PLANE_M, TABLE_COLOUR, ramp)


def _draw_points(image: np.ndarray, points: np.ndarray, colours: np.ndarray, T: np.ndarray,
                 K: np.ndarray) -> None:
    if not len(points):
        return
    h, w = image.shape[:2]
    uv, z = _project(points, T, K)
    ok = z > 1e-6
    uv, z, colours = uv[ok], z[ok], colours[ok]
    # Farther points dimmer; a 2 x 2 splat per point, far to near so near ones win.
    order = np.argsort(-z)
    uv, z, colours = uv[order], z[order], colours[order]
    shade = 1.0 - 0.45 * (z - z.min()) / max(np.ptp(z), 1e-9)
    rgb = np.clip(colours * shade[:, None], 0, 255).astype(np.uint8)
    for du in (0, 1):
        for dv in (0, 1):
            u = np.round(uv[:, 0]).astype(int) + du
            v = np.round(uv[:, 1]).astype(int) + dv
            inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            image[v[inside], u[inside]] = rgb[inside]


def _draw_line(image: np.ndarray, a: np.ndarray, b: np.ndarray, T: np.ndarray, K: np.ndarray,
               colour: np.ndarray) -> None:
    h, w = image.shape[:2]
    uv, z = _project(np.stack([a, b]), T, K)
    if (z <= 1e-6).any():
        return
    n = int(np.ceil(np.abs(uv[1] - uv[0]).max())) + 1
    s = np.linspace(0.0, 1.0, min(n, 4096))[:, None]
    pix = np.round(uv[0] + s * (uv[1] - uv[0])).astype(int)
    for du, dv in ((0, 0), (1, 0), (0, 1)):  # 2-pixel-wide strokes
        u, v = pix[:, 0] + du, pix[:, 1] + dv
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        image[v[inside], u[inside]] = colour


def rank_colours(n: int) -> np.ndarray:
    """Green (best) to red (worst), (n, 3) uint8."""
    f = np.linspace(0.0, 1.0, max(n, 1))[:n, None]
    return (np.array([20, 170, 40]) * (1 - f) + np.array([220, 30, 30]) * f).astype(np.uint8)


def write_png(path: str | Path, image: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 RGB image as PNG (zlib, no filter)."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    h, w = image.shape[:2]
    raw = b"".join(b"\x00" + image[row].tobytes() for row in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))
    write_bytes_atomic(path, png)
