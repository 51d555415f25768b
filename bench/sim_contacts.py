"""Why grasps slip: the Panda's finger contacts in grasp-sim's rounds, measured in pybullet.

    python bench/sim_contacts.py --scenes mixed --seeds 3 14 17 18 [--checkpoint PT] [--ycb DIR]

Runs grasp-sim's rounds with the default hand against a grasp-server it starts (the shipped
models unless told) and prints, per executed attempt, once both fingers have held the same
object for CLOSED_STEPS physics steps: the outcome, the object and its mass, each finger's
contact points on it (how many, the mean |cos| of their normals against the closing axis: 1
is antipodal, and the friction cone of the pads on an object of friction 0.5 ends at 0.89;
the normal force), the weight's lever (the horizontal distance from the contacts' midpoint
to the object's true centre of mass) and how far the object moved in the hand's frame from
then to the end of the hold. The simulator's truth: a diagnosis, not a planner's input.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from common import add_model_arguments, add_ycb_argument, model_flags  # bench/, beside this script

from graspd.client.local_server import LocalServer
from graspd.client.sdk import GraspClient
from graspd.sim_client.clutter_removal import SCENE_KINDS, AttemptRecord, run_round, scene_models
from graspd.sim_client.planners import ServerPlanner
from graspd.sim_client.scene import Scene, pose_matrix

CLOSED_STEPS = 60  # physics steps (0.25 s) both fingers must have held the object: closed, settled
HAND_BODY = b"panda_hand"


def _pose(client, body: int) -> np.ndarray:
    return pose_matrix(client, *client.getBasePositionAndOrientation(body))


class ContactProbe:
    """A grasp-sim step hook for one attempt: the finger contacts once closed, and the held
    object's pose in the hand's frame then and at the end."""

    def __init__(self, scene: Scene) -> None:
        self.scene, self.client = scene, scene.client
        self.held_for = 0
        self.closed: dict | None = None
        self.last_in_hand: np.ndarray | None = None
        self.hand: int | None = None  # the hand's body, found at the attempt's first step

    def _find_hand(self) -> int | None:
        for k in range(self.client.getNumBodies()):
            body = self.client.getBodyUniqueId(k)
            if self.client.getBodyInfo(body)[1] == HAND_BODY:
                return body
        return None

    def __call__(self, step: int) -> None:
        if self.hand is None:
            self.hand = self._find_hand()
            if self.hand is None:
                return
        hand = self.hand
        T_hand = _pose(self.client, hand)
        if self.closed is not None:
            body = self.closed["body"]
            self.last_in_hand = np.linalg.inv(T_hand) @ _pose(self.client, body)
            return
        by_body: dict[int, dict[int, list]] = {}
        for point in self.client.getContactPoints(bodyA=hand):
            by_body.setdefault(point[2], {}).setdefault(point[3], []).append(point)
        held = [b for b, links in by_body.items() if len(links) >= 2 and b != self.scene.table_id]
        self.held_for = self.held_for + 1 if held else 0
        if self.held_for < CLOSED_STEPS:
            return
        body = held[0]
        closing = T_hand[:3, 1]
        fingers = []
        for link in sorted(by_body[body]):
            points = by_body[body][link]
            fingers.append((len(points), float(np.mean([abs(np.dot(p[7], closing)) for p in points])),
                            float(sum(p[9] for p in points))))
        grip = np.mean([p[6] for links in by_body[body].values() for p in links], axis=0)
        com = _pose(self.client, body)[:3, 3]
        self.closed = {"body": body, "fingers": fingers, "lever": float(np.linalg.norm((com - grip)[:2])),
                       "mass": self.client.getDynamicsInfo(body, -1)[0],
                       "in_hand": np.linalg.inv(T_hand) @ _pose(self.client, body)}
        self.last_in_hand = self.closed["in_hand"]


class RoundProbes:
    """One ContactProbe an attempt of a round, and the printing of each attempt as it ends."""

    def __init__(self) -> None:
        self.probes: dict[int, ContactProbe] = {}
        self.names: dict[int, str] = {}

    def hook_factory(self, scene: Scene, attempt: int) -> ContactProbe:
        self.names.update({o.body_id: o.model.name for o in scene.objects})
        self.probes[attempt] = ContactProbe(scene)
        return self.probes[attempt]

    def on_attempt(self, record: AttemptRecord) -> None:
        print(self.describe(record), flush=True)

    def describe(self, record: AttemptRecord) -> str:
        head = f"seed {record.seed} attempt {record.attempt}: {record.outcome:<15}"
        probe = self.probes.get(record.attempt)
        if probe is None or probe.closed is None:
            return f"{head} {record.target or '-'} (the fingers never held one object)"
        closed = probe.closed
        moved = np.linalg.norm(probe.last_in_hand[:3, 3] - closed["in_hand"][:3, 3])
        fingers = " | ".join(f"{n} pts cos {cos:.2f} {force:.0f} N" for n, cos, force in closed["fingers"])
        return (f"{head} {self.names.get(closed['body'], '?'):<20} {closed['mass']:.3f} kg | {fingers} | "
                f"lever {100 * closed['lever']:.1f} cm | moved {100 * moved:.1f} cm in the hand")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenes", choices=SCENE_KINDS, default="mixed")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    add_model_arguments(parser)
    add_ycb_argument(parser)
    parser.add_argument("--log", type=Path, default=Path("runs/sim-contacts-server.log"))
    args = parser.parse_args()
    models = scene_models(args.scenes, args.ycb)
    args.log.parent.mkdir(parents=True, exist_ok=True)
    with LocalServer([*model_flags(args), "--torch-threads", "1"], log=args.log) as server:
        server.wait_serving()
        with GraspClient(server.target, timeout=120.0) as client:
            planner = ServerPlanner(client)
            for seed in args.seeds:
                probes = RoundProbes()
                run_round(args.scenes, seed, planner, models, hook_factory=probes.hook_factory,
                          on_attempt=probes.on_attempt)

if __name__ == "__main__":
    main()
