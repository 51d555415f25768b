"""A floating Franka Panda hand in a pybullet scene, and where a GraspNet grasp puts it.

The hand is pybullet_data's ``franka_panda`` hand: its links panda_hand, the two fingers and
panda_grasptarget, and the joints between them, read from ``panda.urdf`` and written out as a
hand-only URDF (the arm is left out, as the paper does "to conserve computation"). A fixed
constraint holds the hand and moves it (VGN's floating gripper); the fingers are
position-controlled prismatic joints with a force limit, kept symmetric by a gear constraint.

Hand frame (pybullet_data): z = approach, y = the fingers' travel, origin at the hand's
flange; the fingers' pads are centred at ``panda_grasptarget``, 0.105 m along z.
"""

from __future__ import annotations

import functools
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet
import pybullet_data
from pybullet_utils.bullet_client import BulletClient

from graspd.core.grasp_set import GraspSet, rotation_to_quaternion_xyzw
from graspd.sim_client.scene import pose_matrix

PANDA_URDF = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
HAND_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger", "panda_grasptarget")
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
PAD_LINK = "panda_grasptarget"
PANDA_MAX_OPENING = 0.08  # m: two fingers of 0.04 m travel each (panda.urdf joint limits)
# N per finger: the Franka Hand's continuous grasping force (Franka Emika's datasheet: 70 N
# continuous, 140 N peak). panda.urdf's effort limit of 20 N (VGN's) let 6-10 cm YCB objects
# of 0.4-1.1 kg slip out on the lift.
FINGER_FORCE = 70.0
FINGER_SPEED = 0.2  # m/s: panda.urdf's velocity limit
HAND_MAX_FORCE = 300.0  # N: the constraint that carries the hand (VGN)
GEAR_MAX_FORCE = 50.0  # N: the constraint keeping the fingers symmetric (VGN)


@dataclass(frozen=True)
class HandGeometry:
    """The hand's numbers as panda.urdf gives them (metres).

    pad_offset: panda_grasptarget along hand z; max_opening: both fingers' travel together.
    """

    pad_offset: float
    max_opening: float


@functools.lru_cache(maxsize=1)
def hand_urdf() -> tuple[Path, HandGeometry]:
    """The hand-only URDF (written once per process into a temporary folder) and its geometry.

    The hand's inertial origin is moved to the flange so that the carrying constraint's
    pivot is the link frame (the hand is driven by the constraint; its inertia hardly matters).
    """
    root = ET.parse(PANDA_URDF).getroot()
    robot = ET.Element("robot", name="panda_hand")
    for link in root.findall("link"):
        if link.get("name") in HAND_LINKS:
            robot.append(link)
    joints = {j.get("name"): j for j in root.findall("joint")
              if j.find("parent").get("link") in HAND_LINKS and j.find("child").get("link") in HAND_LINKS}
    for joint in joints.values():
        robot.append(joint)
    for mesh in robot.iter("mesh"):
        mesh.set("filename", str(PANDA_URDF.parent / mesh.get("filename").removeprefix("package://")))
    hand = next(link for link in robot.findall("link") if link.get("name") == "panda_hand")
    hand.find("inertial/origin").set("xyz", "0 0 0")
    pad = next(j for j in joints.values() if j.find("child").get("link") == PAD_LINK)
    finger = joints[FINGER_JOINTS[0]]
    geometry = HandGeometry(
        pad_offset=float(pad.find("origin").get("xyz").split()[2]),
        max_opening=2.0 * float(finger.find("limit").get("upper")))
    folder = Path(tempfile.mkdtemp(prefix="graspd-panda-"))
    path = folder / "panda_hand.urdf"
    ET.ElementTree(robot).write(path)
    return path, geometry


def hand_poses(grasps: GraspSet, pad_offset: float | None = None) -> np.ndarray:
    """(N, 4, 4) float64 hand-flange poses that put the Panda's pad centre on each grasp's
    contact line.

    graspnetAPI scores force closure on the line through ``translation + depth * approach``
    along the closing axis (the dex-net grasp centre its evaluation builds), so the pads must
    close there, not the fingertips (~7 mm further). Axes: hand z = approach, hand y =
    closing, hand x = y cross z.
    """
    pad_offset = hand_urdf()[1].pad_offset if pad_offset is None else pad_offset
    R = grasps.rotations.astype(np.float64)
    approach, closing = R[:, :, 0], R[:, :, 1]
    T = np.tile(np.eye(4), (len(grasps), 1, 1))
    T[:, :3, 0] = np.cross(closing, approach)
    T[:, :3, 1] = closing
    T[:, :3, 2] = approach
    T[:, :3, 3] = grasps.contact_points - pad_offset * approach
    return T


def pose_to_pybullet(T: np.ndarray) -> tuple[list[float], list[float]]:
    """(position, quaternion xyzw) of a (4, 4) pose."""
    return T[:3, 3].tolist(), rotation_to_quaternion_xyzw(T[:3, :3])[0].astype(np.float64).tolist()


class PandaHand:
    """One floating hand in ``client``'s world, at T_world_hand (4, 4) with the fingers at
    ``opening`` (m). ``remove()`` takes it out of the simulation again."""

    def __init__(self, client: BulletClient, T_world_hand: np.ndarray, opening: float) -> None:
        path, self.geometry = hand_urdf()
        self.client = client
        position, orientation = pose_to_pybullet(np.asarray(T_world_hand, dtype=np.float64))
        self.body_id = client.loadURDF(str(path), position, orientation, useFixedBase=False)
        joints = {client.getJointInfo(self.body_id, j)[1].decode(): j
                  for j in range(client.getNumJoints(self.body_id))}
        self.fingers = tuple(joints[name] for name in FINGER_JOINTS)
        self.constraint = client.createConstraint(self.body_id, -1, -1, -1, pybullet.JOINT_FIXED, [0, 0, 0],
                                                  [0, 0, 0], position, childFrameOrientation=orientation)
        client.changeConstraint(self.constraint, position, orientation, maxForce=HAND_MAX_FORCE)
        gear = client.createConstraint(self.body_id, self.fingers[0], self.body_id, self.fingers[1],
                                       pybullet.JOINT_GEAR, [0, 1, 0], [0, 0, 0], [0, 0, 0])
        client.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=GEAR_MAX_FORCE)
        self.opening_target = float(np.clip(opening, 0.0, self.geometry.max_opening))
        for joint in self.fingers:
            client.resetJointState(self.body_id, joint, 0.5 * self.opening_target)
        self.set_fingers(self.opening_target)
        self.T_target = np.asarray(T_world_hand, dtype=np.float64).copy()

    # -- state ---------------------------------------------------------------------------
    @property
    def pose(self) -> np.ndarray:
        """(4, 4) the flange's pose as simulated (it lags the target when something resists)."""
        return pose_matrix(self.client, *self.client.getBasePositionAndOrientation(self.body_id))

    @property
    def opening(self) -> float:
        """The distance between the finger pads now, metres."""
        return float(sum(self.client.getJointState(self.body_id, j)[0] for j in self.fingers))

    def contacts(self) -> set[int]:
        """Body ids the hand touches now (table included)."""
        return self._touching(self.client.getContactPoints(bodyA=self.body_id))

    def finger_contacts(self) -> set[int]:
        """Body ids that both fingers touch now."""
        left, right = (self._touching(self.client.getContactPoints(bodyA=self.body_id, linkIndexA=j))
                       for j in self.fingers)
        return left & right

    def _touching(self, points: tuple) -> set[int]:
        # Bullet keeps manifold points up to its contact-breaking distance (cm) apart; only
        # points at or below zero distance are touching.
        return {c[2] for c in points if c[8] <= 0.0} - {self.body_id}

    # -- commands ------------------------------------------------------------------------
    def set_target(self, T_world_hand: np.ndarray) -> None:
        self.T_target = np.asarray(T_world_hand, dtype=np.float64).copy()
        position, orientation = pose_to_pybullet(self.T_target)
        self.client.changeConstraint(self.constraint, position, orientation, maxForce=HAND_MAX_FORCE)

    def set_fingers(self, opening: float, force: float = FINGER_FORCE) -> None:
        """Drive both fingers towards ``opening`` (m between the pads) with at most ``force`` N each."""
        self.opening_target = float(np.clip(opening, 0.0, self.geometry.max_opening))
        for joint in self.fingers:
            self.client.setJointMotorControl2(self.body_id, joint, pybullet.POSITION_CONTROL,
                                              targetPosition=0.5 * self.opening_target, force=force,
                                              maxVelocity=FINGER_SPEED)

    def remove(self) -> None:
        self.client.removeConstraint(self.constraint)
        self.client.removeBody(self.body_id)
