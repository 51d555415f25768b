"""Pinhole camera intrinsics and depth back-projection, with numpy alone.

Convention (OpenCV): camera x right, y down, z forward; pixel (u, v) = (column, row) with
integer coordinates at pixel centres, so u = fx * x / z + cx and v = fy * y / z + cy.
Numpy only: robot controllers back-project their own depth images with it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

# Focal lengths a real camera has, in pixels: below 1 px a pixel spans more than 45 degrees;
# 1e6 px is a 0.06 degree field over 1000 pixels. Outside, back-projection overflows or
# collapses every point onto the axis.
MIN_FOCAL_PX, MAX_FOCAL_PX = 1.0, 1e6


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics: image size in pixels, focal lengths and principal point in pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
                raise ValueError(f"CameraIntrinsics.{name} must be a positive integer, got {value!r}")
        for name in ("fx", "fy"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.number)) and np.isfinite(value)
                    and MIN_FOCAL_PX <= value <= MAX_FOCAL_PX):
                raise ValueError(f"CameraIntrinsics.{name} must be a focal length in [{MIN_FOCAL_PX:g}, "
                                 f"{MAX_FOCAL_PX:g}] pixels, got {value!r}")
        for name, size in (("cx", self.width), ("cy", self.height)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.number)) and 0 <= value < size):
                raise ValueError(f"CameraIntrinsics.{name} must lie inside the image [0, {size}), "
                                 f"got {value!r}")

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the camera matrix's usual name
        """(3, 3) float64 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape as numpy orders it: (height, width)."""
        return self.height, self.width

    def to_dict(self) -> dict[str, int | float]:
        return asdict(self)

    @classmethod
    def from_matrix(cls, K: np.ndarray, image_shape: tuple[int, ...]) -> CameraIntrinsics:  # noqa: N803
        """From a (3, 3) camera matrix and the image's numpy shape (height, width, ...)."""
        K = np.asarray(K, dtype=np.float64)
        return cls(int(image_shape[1]), int(image_shape[0]), float(K[0, 0]), float(K[1, 1]),
                   float(K[0, 2]), float(K[1, 2]))

    @classmethod
    def from_dict(cls, values: dict) -> CameraIntrinsics:
        return cls(width=int(values["width"]), height=int(values["height"]), fx=float(values["fx"]),
                   fy=float(values["fy"]), cx=float(values["cx"]), cy=float(values["cy"]))


# RealSense D435-like: the colour stream at 640 x 480 (fx = fy ~ 616 px, a 55 x 43 deg field of view).
REALSENSE_D435 = CameraIntrinsics(640, 480, 616.0, 616.0, 320.0, 240.0)


def depth_to_points(depth_m: np.ndarray, intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Back-project a depth image to camera-frame points.

    depth_m: (H, W) depth in metres along the camera z axis; 0, NaN and inf mark no return.
    Returns: points (N, 3) float32 in the OpenCV camera frame and their flat pixel indices
    (N,) int64 (v * W + u), in row-major pixel order.
    """
    depth = np.asarray(depth_m)
    if depth.shape != intrinsics.shape:
        raise ValueError(f"depth image is {depth.shape}, intrinsics expect {intrinsics.shape}")
    flat = depth.reshape(-1)
    with np.errstate(invalid="ignore"):
        index = np.flatnonzero(np.isfinite(flat) & (flat > 0)).astype(np.int64, copy=False)
    z = flat[index].astype(np.float64)  # float64 arithmetic, rounded once to float32 below
    pixel = index.astype(np.int32)  # numpy divides int32 with SIMD, ~20x faster than int64
    v = pixel // np.int32(intrinsics.width)
    u = pixel - v * np.int32(intrinsics.width)
    points = np.empty((len(z), 3), dtype=np.float32)
    points[:, 0] = (u - intrinsics.cx) * z / intrinsics.fx
    points[:, 1] = (v - intrinsics.cy) * z / intrinsics.fy
    points[:, 2] = z
    return points, index
