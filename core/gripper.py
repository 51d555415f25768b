"""The parallel-jaw gripper: one frozen spec used by labels, decode, collision checks and the simulator.

Grasp frame (GraspNet): x = approach, y = closing (finger to finger), z = x cross y.
The grasp translation is the origin; the fingers' inner faces sit at y = +-width/2 and
run along x from -depth_base to the grasp depth; the palm ("bottom") is a slab of
thickness finger_width behind x = -depth_base spanning the outer width.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class GripperSpec:
    """Box model of a two-finger gripper, metres.

    The defaults are graspnetAPI's evaluation gripper (docs/CONVENTIONS.md "Evaluation") with GSNet's
    model-free collision parameters (finger_length, approach_distance).
    """

    name: str = "graspnet"
    max_width: float = 0.10  # widest opening, docs/CONVENTIONS.md "Discretisation"
    height: float = 0.02  # finger extent along z
    finger_width: float = 0.01  # finger thickness along y
    depth_base: float = 0.02  # finger length behind the grasp point
    finger_length: float = 0.06  # GSNet model-free collision detector
    approach_distance: float = 0.05  # GSNet model-free collision detector

    def __post_init__(self) -> None:
        for field, value in asdict(self).items():
            if field != "name" and not (isinstance(value, (int, float)) and value > 0):
                raise ValueError(f"GripperSpec.{field} must be a positive number, got {value!r}")

    def final_pose_boxes(self, widths: np.ndarray,
                         depths: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """graspnetAPI's box gripper at its final pose, in each grasp's frame: "left" and "right"
        finger and "palm" -> (lo, hi) corners, (N, 3) float64 each. The fingers' inner faces
        sit at y = -+width/2 and run along x from -depth_base to the grasp depth; the palm is a
        finger_width slab behind them spanning the outer width. (GSNet's model-free check,
        models/collision_detector.py, is a different box model: fingers of finger_length
        ending at the depth, and the approach corridor behind the palm.)"""
        w = np.asarray(widths, dtype=np.float64).reshape(-1)
        d = np.asarray(depths, dtype=np.float64).reshape(-1)
        hw, fw, db, h2 = w / 2, self.finger_width, self.depth_base, self.height / 2
        n = np.full_like(w, 1.0)
        return {
            "left": (np.stack([-db * n, -(hw + fw), -h2 * n], 1), np.stack([d, -hw, h2 * n], 1)),
            "right": (np.stack([-db * n, hw, -h2 * n], 1), np.stack([d, hw + fw, h2 * n], 1)),
            "palm": (np.stack([-(db + fw) * n, -(hw + fw), -h2 * n], 1),
                     np.stack([-db * n, hw + fw, h2 * n], 1)),
        }

    def to_dict(self) -> dict[str, float | str]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> GripperSpec:
        return cls(**{k: (v if k == "name" else float(v)) for k, v in values.items()})


GRASPNET_GRIPPER = GripperSpec()

# Franka Panda hand: 0.08 m stroke (2 x 0.04 m fingers); pads are ~0.02 m high.
PANDA_GRIPPER = GripperSpec(name="panda", max_width=0.08)

GRIPPERS: dict[str, GripperSpec] = {g.name: g for g in (GRASPNET_GRIPPER, PANDA_GRIPPER)}
