"""Cameras in a scene: pose sampling, depth / RGB / instance rendering, D435-like depth noise.

Camera poses are T_world_cam in the OpenCV convention (x right, y down, z forward), the
convention of ``graspd.core.camera``. pybullet (OpenGL) wants a world -> eye matrix with
y up and z backward plus a clip-space projection, both column-major; the conversion lives
here alone. Rendering uses ER_TINY_RENDERER: CPU only, no display or EGL needed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet

from graspd.core.camera import CameraIntrinsics
from graspd.core.transforms import look_at_poses
from graspd.sim_client.scene import Scene

# OpenCV camera axes (x right, y down, z forward) -> OpenGL eye axes (x right, y up, z back).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])
# TinyRenderer samples pixel column i at window x = i but, as it flips rows to top-first,
# row i at window y = H - 1 - i, i.e. at v = i + 1 in top-down projected coordinates. So
# OpenCV pixel centres (integer u, v) need cy + 1 in the projection (tests/sim_client
# test_scene.py checks the alignment to a quarter pixel).
_TINY_RENDERER_ROW_OFFSET = 1.0

# Depth noise defaults, RealSense D435-like. The quadratic term is Intel's stereo RMS error
# model z^2 * subpixel / (focal_px * baseline): subpixel 0.08, focal 640 px (1280 x 720),
# baseline 50 mm -> 0.0025 /m (Intel, "Tuning depth cameras for best performance").
DEPTH_SIGMA_BASE = 0.001  # m
DEPTH_SIGMA_QUADRATIC = 0.0025  # 1/m
DEPTH_EDGE_THRESHOLD = 0.01  # m: a jump this large to a 4-neighbour marks a depth edge
DEPTH_EDGE_DROPOUT = 0.5  # stereo matching fails on about half the pixels along depth edges
DEPTH_QUANTISATION = 0.001  # m, the D435's default depth unit (z16 at depth scale 0.001)


def sample_camera_poses(n: int, rng: np.random.Generator, distance: tuple[float, float] = (0.55, 0.85),
                        elevation_deg: tuple[float, float] = (35.0, 80.0),
                        target_jitter: float = 0.05) -> np.ndarray:
    """n cameras looking at the table centre from around it.

    Azimuths are stratified (one per 360/n degree sector, random offset and position inside
    it); distance (m) and elevation above the table plane (degrees) uniform in their
    ranges; each camera aims at a point jittered by up to ``target_jitter`` m in x and y.
    Returns: (n, 4, 4) float64 T_world_cam, OpenCV convention, image y pointing down the
    world's vertical (the horizon stays level).
    """
    if not 0.0 < elevation_deg[0] <= elevation_deg[1] < 90.0:
        raise ValueError(f"elevation_deg must satisfy 0 < low <= high < 90, got {elevation_deg}")
    if not 0.0 < distance[0] <= distance[1]:
        raise ValueError(f"distance must satisfy 0 < low <= high, got {distance}")
    azimuth = 2.0 * np.pi * (rng.uniform() + np.arange(n) + rng.uniform(size=n)) / max(n, 1)
    elevation = np.deg2rad(rng.uniform(*elevation_deg, size=n))
    radius = rng.uniform(*distance, size=n)
    target = np.zeros((n, 3))
    target[:, :2] = rng.uniform(-target_jitter, target_jitter, size=(n, 2))
    direction = np.stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                          np.sin(elevation)], axis=-1)
    return look_at_poses(target + radius[:, None] * direction, target)


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """One camera image of a scene.

    depth: (H, W) float32 metres along the camera z axis, 0 = no return (beyond ``far``);
    rgb: (H, W, 3) uint8; instance: (H, W) int32, 0 = table / background, else the
    scene's instance_id; T_world_cam: (4, 4) float64, OpenCV convention.
    """

    depth: np.ndarray
    rgb: np.ndarray
    instance: np.ndarray
    intrinsics: CameraIntrinsics
    T_world_cam: np.ndarray


def view_matrix(T_world_cam: np.ndarray) -> list[float]:
    """pybullet's view matrix (world -> OpenGL eye, 16 floats column-major) of an OpenCV pose."""
    T = _CV_TO_GL @ np.linalg.inv(np.asarray(T_world_cam, dtype=np.float64))
    return T.flatten(order="F").tolist()


def projection_matrix(intrinsics: CameraIntrinsics, near: float, far: float) -> list[float]:
    """OpenGL projection (16 floats column-major) reproducing the pinhole K on TinyRenderer's grid.

    With window coordinates u = (x_ndc + 1) W / 2 and top-down v = (1 - y_ndc) H / 2, it
    maps a point to u = fx x / z + cx and v = fy y / z + cy + row offset.
    """
    w, h = intrinsics.width, intrinsics.height
    cx, cy = intrinsics.cx, intrinsics.cy + _TINY_RENDERER_ROW_OFFSET
    P = np.array([
        [2.0 * intrinsics.fx / w, 0.0, 1.0 - 2.0 * cx / w, 0.0],
        [0.0, 2.0 * intrinsics.fy / h, 2.0 * cy / h - 1.0, 0.0],
        [0.0, 0.0, -(far + near) / (far - near), -2.0 * far * near / (far - near)],
        [0.0, 0.0, -1.0, 0.0],
    ])
    return P.flatten(order="F").tolist()


def linearise_depth(zbuffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """OpenGL depth buffer values in [0, 1] -> metric depth along the camera z axis, float32.

    Values at the far plane (nothing hit) become 0.
    """
    d = np.asarray(zbuffer, dtype=np.float64)
    depth = far * near / (far - (far - near) * d)
    # Float32 z-buffers reach 1 - 6e-8 at best; anything that close to far is background.
    depth[d >= 1.0 - 1e-7] = 0.0
    return depth.astype(np.float32)


def render_frame(scene: Scene, intrinsics: CameraIntrinsics, T_world_cam: np.ndarray, near: float = 0.1,
                 far: float = 2.0) -> RenderedFrame:
    """Render depth, RGB and instance masks of ``scene`` from an OpenCV camera pose (4, 4)."""
    if not 0.0 < near < far:
        raise ValueError(f"need 0 < near < far, got near={near}, far={far}")
    T_world_cam = np.array(T_world_cam, dtype=np.float64)
    if T_world_cam.shape != (4, 4):
        raise ValueError(f"T_world_cam must be 4x4, got {T_world_cam.shape}")
    h, w = intrinsics.shape
    _, _, rgba, zbuffer, segmentation = scene.client.getCameraImage(
        w, h, viewMatrix=view_matrix(T_world_cam), projectionMatrix=projection_matrix(intrinsics, near, far),
        shadow=0, renderer=pybullet.ER_TINY_RENDERER)
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[..., :3].copy()
    depth = linearise_depth(np.asarray(zbuffer, dtype=np.float32).reshape(h, w), near, far)
    segmentation = np.asarray(segmentation, dtype=np.int64).reshape(h, w)
    # Body id -> instance id; background (-1) and the table (and any unknown body) -> 0.
    lookup = np.zeros(max(segmentation.max(), 0) + 2, dtype=np.int32)
    for body_id, instance_id in scene.body_to_instance().items():
        if body_id < len(lookup) - 1:
            lookup[body_id + 1] = instance_id
    instance = lookup[np.clip(segmentation, -1, None) + 1]
    instance[depth == 0] = 0
    T_world_cam.setflags(write=False)
    return RenderedFrame(depth, rgb, instance, intrinsics, T_world_cam)


@dataclass(frozen=True)
class DepthNoise:
    """D435-like depth corruption: Gaussian sigma(z) = sigma_base + sigma_quadratic z^2 (m),
    dropout of pixels on depth edges, and quantisation to ``quantisation`` metres (0 = none)."""

    enabled: bool = True
    sigma_base: float = DEPTH_SIGMA_BASE
    sigma_quadratic: float = DEPTH_SIGMA_QUADRATIC
    edge_threshold: float = DEPTH_EDGE_THRESHOLD
    edge_dropout: float = DEPTH_EDGE_DROPOUT
    quantisation: float = DEPTH_QUANTISATION

    def __post_init__(self) -> None:
        for name in ("sigma_base", "sigma_quadratic", "quantisation"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value >= 0):
                raise ValueError(f"DepthNoise.{name} must be a number >= 0, got {value!r}")
        if not (isinstance(self.edge_threshold, (int, float)) and self.edge_threshold > 0):
            raise ValueError(f"DepthNoise.edge_threshold must be positive, got {self.edge_threshold!r}")
        if not (isinstance(self.edge_dropout, (int, float)) and 0 <= self.edge_dropout <= 1):
            raise ValueError(f"DepthNoise.edge_dropout must be a probability in [0, 1], "
                             f"got {self.edge_dropout!r}")


def apply_depth_noise(depth: np.ndarray, rng: np.random.Generator,
                      noise: DepthNoise = DepthNoise()) -> np.ndarray:
    """A noisy copy of ``depth`` ((H, W) metres, 0 / non-finite = no return), float32.

    Only valid pixels change; a pixel pushed to <= 0 by the noise becomes 0. Edges are found
    on the clean input, so the Gaussian noise itself never creates dropouts.
    """
    clean = np.asarray(depth, dtype=np.float32)
    out = clean.copy()
    if not noise.enabled:
        return out
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(clean) & (clean > 0)
    z = clean[valid].astype(np.float64)
    noisy = z + rng.normal(size=z.shape) * (noise.sigma_base + noise.sigma_quadratic * z**2)
    if noise.quantisation > 0:
        noisy = np.round(noisy / noise.quantisation) * noise.quantisation
    noisy[noisy <= 0] = 0.0
    out[valid] = noisy
    if noise.edge_dropout > 0:
        edges = depth_edges(clean, noise.edge_threshold)
        out[edges & (rng.uniform(size=clean.shape) < noise.edge_dropout)] = 0.0
    return out


def depth_edges(depth: np.ndarray, threshold: float) -> np.ndarray:
    """(H, W) bool: valid pixels whose depth differs from a valid 4-neighbour by more than threshold."""
    d = np.asarray(depth, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(d) & (d > 0)
    edges = np.zeros(d.shape, dtype=bool)
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis], b[axis] = slice(1, None), slice(None, -1)
        a, b = tuple(a), tuple(b)
        with np.errstate(invalid="ignore"):
            jump = valid[a] & valid[b] & (np.abs(d[a] - d[b]) > threshold)
        edges[a] |= jump
        edges[b] |= jump
    return edges
