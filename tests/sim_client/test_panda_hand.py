"""Where a GraspNet grasp puts the Panda hand: the pads close on the contact line."""

from __future__ import annotations

import numpy as np
import pytest

from graspd.sim_client.hand_collision import hand_part_poses
from graspd.sim_client.panda_hand import PAD_LINK, PandaHand, hand_poses, hand_urdf
from graspd.sim_client.scene import Scene

from .conftest import top_grasp


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_the_hand_geometry_is_pybullet_datas():
    _, geometry = hand_urdf()
    assert geometry.pad_offset == pytest.approx(0.105)
    assert geometry.max_opening == pytest.approx(0.08)
    # The finger joints sit 0.0584 m along z and slide along +-y (the collision model's reading).
    fingers = {name: T for name, T in hand_part_poses(np.eye(4), 0.04) if "finger" in name}
    np.testing.assert_allclose(fingers["panda_leftfinger"][:3, 3], [0.0, 0.02, 0.0584])
    np.testing.assert_allclose(fingers["panda_rightfinger"][:3, 3], [0.0, -0.02, 0.0584])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_pad_centre_lands_on_the_contact_line_and_the_axes_follow_the_grasp(seed):
    rng = np.random.default_rng(seed)
    R = random_rotation(rng)
    depth = float(rng.choice([0.01, 0.02, 0.03, 0.04]))
    grasp = top_grasp(rng.uniform(-0.1, 0.1, 3) + [0, 0, 0.3], R[:, 1], 0.05, depth, approach=R[:, 0])
    T = hand_poses(grasp)[0]
    contact = grasp.translations[0] + depth * grasp.approaches[0]
    with Scene() as scene:
        hand = PandaHand(scene.client, T, 0.05)
        links = {scene.client.getJointInfo(hand.body_id, j)[12].decode(): j
                 for j in range(scene.client.getNumJoints(hand.body_id))}
        pad = np.array(scene.client.getLinkState(hand.body_id, links[PAD_LINK])[4])
        np.testing.assert_allclose(pad, contact, atol=1e-5)
        np.testing.assert_allclose(hand.pose[:3, 2], grasp.approaches[0], atol=1e-5)
        np.testing.assert_allclose(hand.pose[:3, 1], grasp.closing_axes[0], atol=1e-5)
        assert hand.opening == pytest.approx(0.05, abs=1e-6)


def test_the_fingertips_reach_past_the_contact_line():
    """The pads, not the tips, are on the line: the tips sit ~7 mm beyond it, which is why a
    grasp whose tips were put on the line would close that much too high."""
    contact = np.array([0.0, 0.0, 0.3])
    grasp = top_grasp(contact, np.array([0.0, 1.0, 0.0]), 0.04)
    with Scene() as scene:
        hand = PandaHand(scene.client, hand_poses(grasp)[0], 0.04)
        # AABBs carry Bullet's collision margin (a few mm at most), so they bound the tips from below.
        lowest = [scene.client.getAABB(hand.body_id, j)[0][2] for j in hand.fingers]
    tip_beyond = contact[2] - np.array(lowest)
    assert np.all((tip_beyond > 0.006) & (tip_beyond < 0.012)), tip_beyond


def test_the_finger_pads_carry_panda_urdfs_contact_friction_and_stiffness():
    """Lateral and spinning (torsional) friction, stiffness and damping of the pads are what
    pybullet_data's panda.urdf gives them, as simulated (docs/CONVENTIONS.md "Contact")."""
    import xml.etree.ElementTree as ET

    from graspd.sim_client.panda_hand import PANDA_URDF

    root = ET.parse(PANDA_URDF).getroot()
    with Scene() as scene:
        hand = PandaHand(scene.client, np.eye(4), 0.04)
        for joint in hand.fingers:
            name = scene.client.getJointInfo(hand.body_id, joint)[12].decode()
            contact = root.find(f"link[@name='{name}']/contact")
            expected = {tag: float(contact.find(tag).get("value"))
                        for tag in ("lateral_friction", "spinning_friction", "stiffness", "damping")}
            info = scene.client.getDynamicsInfo(hand.body_id, joint)
            simulated = {"lateral_friction": info[1], "spinning_friction": info[7], "damping": info[8],
                         "stiffness": info[9]}
            assert simulated == pytest.approx(expected)
            assert expected["spinning_friction"] > 0
