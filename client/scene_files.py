"""Input files of the client CLI: point clouds (.ply / .pcd by open3d, .npy) and 16-bit depth
PNGs with their intrinsics; every failure is an InputError naming the file and the reason."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graspd.core.camera import CameraIntrinsics, depth_to_points


class InputError(Exception):
    """A missing or unreadable input file, or a missing optional reader: exit 2."""


@dataclass(frozen=True)
class SceneInput:
    """A loaded input file: camera-frame points (N, 3) metres, or a raw depth image and its camera."""

    points: np.ndarray | None = None
    rgb: np.ndarray | None = None
    depth: np.ndarray | None = None
    intrinsics: CameraIntrinsics | None = None

    def cloud(self, depth_scale: float) -> np.ndarray:
        """Camera-frame points (N, 3) metres, back-projecting a depth image."""
        if self.points is not None:
            return self.points
        depth_m = self.depth / depth_scale if self.depth.dtype == np.uint16 else self.depth
        return depth_to_points(depth_m, self.intrinsics)[0]


def load_scene(path: Path, intrinsics_path: Path | None = None) -> SceneInput:
    """Read FILE: .ply/.pcd (open3d), .npy (N, 3) metres, or a 16-bit depth .png (+ intrinsics)."""
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if (suffix == ".png") != (intrinsics_path is not None):
        raise InputError(f"{path}: a depth .png needs --intrinsics, and --intrinsics needs a depth .png")
    if suffix in (".ply", ".pcd"):
        return _read_cloud(path)
    if suffix == ".npy":
        return SceneInput(points=_read_npy(path))
    if suffix == ".png":
        intrinsics = _read_intrinsics(intrinsics_path)
        depth = _read_depth_png(path)
        if depth.shape != intrinsics.shape:
            raise InputError(f"{path}: depth image is {depth.shape[1]} x {depth.shape[0]} pixels, "
                             f"--intrinsics says {intrinsics.width} x {intrinsics.height}")
        return SceneInput(depth=depth, intrinsics=intrinsics)
    raise InputError(f"{path}: unknown input type {suffix!r}; expected .ply, .pcd, .npy or a depth .png")


def _read_cloud(path: Path) -> SceneInput:
    try:
        import open3d as o3d
    except ImportError:
        raise InputError(f"{path}: reading {path.suffix} files needs open3d (pip install open3d)") from None
    cloud = o3d.io.read_point_cloud(str(path))
    if not cloud.has_points():
        raise InputError(f"{path}: no points (not a readable point cloud?)")
    rgb = None
    if cloud.has_colors():
        rgb = np.clip(np.round(np.asarray(cloud.colors) * 255.0), 0, 255).astype(np.uint8)
    return SceneInput(points=np.asarray(cloud.points, dtype=np.float32), rgb=rgb)


def _read_npy(path: Path) -> np.ndarray:
    try:
        points = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise InputError(f"{path}: not a readable .npy array ({err})") from None
    if points.ndim != 2 or points.shape[1] != 3 or not np.issubdtype(points.dtype, np.number):
        raise InputError(f"{path}: expected an (N, 3) array of points in metres, got {points.dtype} "
                         f"{points.shape}")
    return points


def _read_intrinsics(path: Path) -> CameraIntrinsics:
    try:
        return CameraIntrinsics.from_dict(json.loads(read_text(path, "--intrinsics")))
    except (ValueError, KeyError, TypeError) as err:
        raise InputError(f"--intrinsics {path}: expected JSON with width, height, fx, fy, cx, cy "
                         f"({err})") from None


def _read_depth_png(path: Path) -> np.ndarray:
    """(H, W) uint16 raw depth, read with open3d if installed, else pillow."""
    try:
        import open3d as o3d
    except ImportError:
        o3d = None
    if o3d is not None:
        depth = np.asarray(o3d.io.read_image(str(path)))
    else:
        try:
            from PIL import Image
        except ImportError:
            raise InputError(f"{path}: reading a depth .png needs open3d or pillow "
                             "(pip install pillow)") from None
        try:
            with Image.open(path) as image:
                depth = np.asarray(image)
        except OSError as err:
            raise InputError(f"{path}: not a readable PNG ({err})") from None
    # Older pillow opens 16-bit greyscale as 32-bit mode "I"; the values still fit.
    if depth.dtype == np.int32 and depth.size and depth.min() >= 0 and depth.max() < 2**16:
        depth = depth.astype(np.uint16)
    if depth.ndim != 2 or depth.dtype != np.uint16:
        raise InputError(f"{path}: expected a 16-bit single-channel depth PNG, got {depth.dtype} "
                         f"{depth.shape}")
    return depth


def read_text(path: Path, option: str) -> str:
    try:
        return path.read_text()
    except OSError as err:
        raise InputError(f"{option} {path}: {err.strerror or err}") from None
