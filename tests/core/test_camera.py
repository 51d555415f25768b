from __future__ import annotations

import numpy as np
import pytest

from graspd.core.camera import REALSENSE_D435, CameraIntrinsics, depth_to_points


@pytest.mark.parametrize(("field", "value"), [
    ("width", 0), ("height", -480), ("width", 640.0), ("fx", 0.0), ("fy", -1.0), ("fx", float("nan")),
    ("cx", -1.0), ("cx", 640.0), ("cy", 480.5),
])
def test_intrinsics_validation_names_the_field(field: str, value: float) -> None:
    values = REALSENSE_D435.to_dict() | {field: value}
    with pytest.raises(ValueError, match=rf"CameraIntrinsics\.{field}\b"):
        CameraIntrinsics(**values)


def test_intrinsics_matrix_and_dict_round_trip() -> None:
    cam = REALSENSE_D435
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (640, 480, 616.0, 616.0, 320.0, 240.0)
    np.testing.assert_array_equal(cam.K, [[616.0, 0, 320.0], [0, 616.0, 240.0], [0, 0, 1]])
    assert cam.K.dtype == np.float64
    assert cam.shape == (480, 640)
    as_text = {k: str(v) for k, v in cam.to_dict().items()}  # e.g. from a YAML/CLI layer
    assert CameraIntrinsics.from_dict(as_text) == cam
    assert CameraIntrinsics.from_dict(cam.to_dict()) == cam


def plane_depth(cam: CameraIntrinsics, normal: np.ndarray, offset: float) -> np.ndarray:
    """Depth image of the plane normal . p = offset, intersected along every pixel's ray."""
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
    rays = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], axis=-1)
    return (offset / (rays @ normal)).astype(np.float32)


def test_depth_to_points_round_trips_a_plane() -> None:
    cam = CameraIntrinsics(64, 48, 50.0, 52.0, 31.5, 24.0)
    normal = np.array([0.2, -0.3, 1.0])
    normal /= np.linalg.norm(normal)
    depth = plane_depth(cam, normal, 0.7)
    depth[3, 5] = 0.0
    depth[10, 7] = np.nan
    depth[20, 30] = np.inf
    points, index = depth_to_points(depth, cam)
    assert points.dtype == np.float32 and points.shape == (64 * 48 - 3, 3)
    assert index.dtype == np.int64
    assert not np.isin([3 * 64 + 5, 10 * 64 + 7, 20 * 64 + 30], index).any()
    np.testing.assert_allclose(points @ normal, 0.7, atol=1e-5)  # on the plane
    # Projecting back gives the pixel each point came from (x right, y down, z forward).
    uv = points[:, :2] / points[:, 2:] * [cam.fx, cam.fy] + [cam.cx, cam.cy]
    np.testing.assert_allclose(uv, np.stack([index % 64, index // 64], axis=-1), atol=1e-3)
    np.testing.assert_array_equal(points[:, 2], depth.reshape(-1)[index])


def test_depth_to_points_axes_and_errors() -> None:
    cam = CameraIntrinsics(4, 3, 2.0, 2.0, 1.0, 1.0)
    depth = np.zeros((3, 4), dtype=np.float32)
    depth[2, 3] = 2.0  # right of and below the principal point
    points, index = depth_to_points(depth, cam)
    np.testing.assert_allclose(points, [[2.0, 1.0, 2.0]])
    np.testing.assert_array_equal(index, [11])
    empty, none = depth_to_points(np.zeros((3, 4)), cam)
    assert empty.shape == (0, 3) and none.shape == (0,)
    with pytest.raises(ValueError, match="expect"):
        depth_to_points(np.zeros((4, 3)), cam)
