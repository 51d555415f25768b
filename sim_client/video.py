"""Pictures of an attempt: an animated GIF of the hand at work, a PNG strip of it, and stills.

A viewer camera (not the planner's) looks at the table from the side at a quarter of the
D435's resolution, so a frame costs ~25 ms in TinyRenderer; frames are taken every
``every`` physics steps (12 = 20 frames per simulated second).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from graspd.core.camera import CameraIntrinsics
from graspd.core.transforms import look_at_poses
from graspd.sim_client.rendering import render_frame
from graspd.sim_client.scene import TIME_STEP, Scene

VIEWER = CameraIntrinsics(320, 240, 308.0, 308.0, 160.0, 120.0)  # the D435's field of view, halved
VIEWER_EYE = (0.50, -0.50, 0.45)  # m: a three-quarter view of the workspace and the lift above it
VIEWER_TARGET = (0.0, 0.0, 0.12)
FRAME_EVERY_STEPS = 12
STRIP_FRAMES = 6


def viewer_image(scene: Scene) -> np.ndarray:
    """(H, W, 3) uint8 RGB of the scene from the viewer camera."""
    T = look_at_poses(np.array(VIEWER_EYE), np.array(VIEWER_TARGET))[0]
    return render_frame(scene, VIEWER, T).rgb


class AttemptVideo:
    """A physics-step hook that collects viewer frames; ``save(path)`` writes the GIF."""

    def __init__(self, scene: Scene, every: int = FRAME_EVERY_STEPS) -> None:
        if every < 1:
            raise ValueError(f"every must be >= 1 step, got {every}")
        self.scene, self.every = scene, every
        self.frames: list[np.ndarray] = [viewer_image(scene)]

    def __call__(self, step: int) -> None:
        if step % self.every == 0:
            self.frames.append(viewer_image(self.scene))

    def save(self, path: Path) -> Path:
        images = [Image.fromarray(f) for f in self.frames]
        frame_ms = round(1000 * self.every * TIME_STEP)
        images[0].save(path, save_all=True, append_images=images[1:], duration=frame_ms, loop=0)
        return path

    def save_strip(self, path: Path, count: int = STRIP_FRAMES) -> Path:
        """``count`` frames evenly spaced from the first to the last, side by side, as one PNG."""
        picks = np.linspace(0, len(self.frames) - 1, min(count, len(self.frames))).round().astype(int)
        return save_png(path, np.concatenate([self.frames[i] for i in picks], axis=1))


def save_png(path: Path, image: np.ndarray) -> Path:
    Image.fromarray(np.asarray(image, dtype=np.uint8)).save(path)
    return path
