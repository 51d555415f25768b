"""The PNG renderer's scene colours: the supporting plane found in any frame, the objects
coloured by their height above it, the view from the objects' side."""

from __future__ import annotations

import numpy as np
import pytest

from graspd.client.render import TABLE_COLOUR, height_colours, render_grasps, support_plane
from graspd.core.grasp_set import GraspSet


def table_with_a_box(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """World frame (z up): a 0.5 m table with 1 mm noise and a 6 cm box's top 5 cm above it;
    returns the points and whether each is the box's."""
    table = np.c_[rng.uniform(-0.25, 0.25, (8000, 2)), rng.normal(0, 0.001, 8000)]
    box = np.c_[rng.uniform(0.05, 0.11, (1500, 2)), np.full(1500, 0.05)]
    return np.concatenate([table, box]), np.r_[np.zeros(8000, bool), np.ones(1500, bool)]


@pytest.mark.parametrize("frame", ["world", "camera"])
def test_the_plane_and_the_objects_are_found_in_any_frame(frame: str) -> None:
    points, on_box = table_with_a_box(np.random.default_rng(0))
    up = np.array([0.0, 0.0, 1.0])
    if frame == "camera":  # looking straight down from 0.6 m, OpenCV axes: the table's up is -z
        points, up = np.c_[points[:, 0], -points[:, 1], 0.6 - points[:, 2]], np.array([0.0, 0.0, -1.0])
    origin, axes = support_plane(points)
    assert axes[2] @ up > 0.999 and np.linalg.det(axes) == pytest.approx(1.0)
    assert abs((origin - points[~on_box].mean(axis=0)) @ up) < 0.001
    colours = height_colours(points, (origin, axes))
    is_table = (colours == TABLE_COLOUR).all(axis=1)
    assert is_table[~on_box].mean() > 0.99 and not is_table[on_box].any()


def test_the_render_shows_the_box_in_colour_above_a_grey_table(tmp_path) -> None:
    points, _ = table_with_a_box(np.random.default_rng(1))
    image = render_grasps(points, GraspSet(), tmp_path / "scene.png")
    assert (tmp_path / "scene.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    drawn = image[(image != 255).any(axis=-1)].astype(int)
    grey = np.abs(drawn - drawn.mean(axis=-1, keepdims=True)).max(axis=-1) < 12
    assert 0.5 < grey.mean() < 0.97  # mostly table, and a coloured box on it


def test_the_viewer_geometries_and_a_headless_show(monkeypatch) -> None:
    pytest.importorskip("open3d")
    from graspd.client.render import gripper_segments
    from graspd.client.viewer import scene_geometries, show_grasps

    points, _ = table_with_a_box(np.random.default_rng(2))
    rows = np.zeros((3, 17), np.float32)
    rows[:, 1], rows[:, 2], rows[:, 3] = 0.05, 0.02, 0.02
    rows[:, 4:13] = np.eye(3).reshape(-1)
    rows[:, 13:16] = [[0.08, 0.08, 0.1], [0.0, 0.0, 0.1], [0.1, -0.1, 0.1]]
    grasps = GraspSet(rows)
    cloud, lines = scene_geometries(points, grasps)
    assert len(cloud.points) == len(points) and len(cloud.colors) == len(points)
    per_grasp = gripper_segments(grasps).shape[1]
    assert len(lines.lines) == 3 * per_grasp and len(lines.colors) == 3 * per_grasp
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(RuntimeError, match="no display"):
        show_grasps(points, grasps)
