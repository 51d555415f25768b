"""A grasp-sim plug-in planner that records how sound a grasp-server's candidates are.

It plans as grasp-sim's own server planner does (a running grasp-server at
GRASPD_TARGET, default localhost:50051; the same request, the same hand), and for every
attempt writes CANDIDATE_DUMP/NNNNN.npz: the observed world-frame cloud (`points`), the
camera pose (`cam`), the candidates (`grasps`, GraspSet rows) and the friction each needs on
the true meshes (`mu`, `evaluation.sim_oracle.true_friction`; 0 = not force-closure). Only a
simulator knows the truth, so this is a study instrument, read by tools/rerank_study.py:

    grasp-server --checkpoint models/checkpoints/erf-cpu.pt &
    CANDIDATE_DUMP=runs/dump-large PYTHONPATH=tools grasp-sim --planner candidate_dump:PLANNER \\
        --scenes large --object-friction 0.5 --rounds 20 --seed 0 --out runs/sim-dump-large
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from graspd.client.sdk import DEFAULT_TARGET, GraspClient
from graspd.evaluation.sim_oracle import true_friction
from graspd.sim_client.observation import Observation
from graspd.sim_client.planners import Plan, ServerPlanner
from graspd.sim_client.scene import Scene


class CandidateDump:
    """``plan_from_truth`` plans through the server and records the candidates' truth."""

    def __init__(self, out: Path, target: str) -> None:
        self.out = out
        self.server = ServerPlanner(GraspClient(target))
        self.count = 0

    def __call__(self, observation: Observation) -> Plan:
        raise TypeError("candidate_dump records the true friction: grasp-sim calls plan_from_truth")

    def plan_from_truth(self, observation: Observation, scene: Scene) -> Plan:
        plan = self.server(observation)
        if len(plan.grasps) and scene.objects:
            mu, _ = true_friction(scene, plan.grasps)
            self.out.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(self.out / f"{self.count:05d}.npz", points=observation.points_world(),
                                cam=observation.T_world_cam, grasps=plan.grasps.array, mu=mu)
            self.count += 1
        return plan


PLANNER = CandidateDump(Path(os.environ.get("CANDIDATE_DUMP", "runs/candidate-dump")),
                        os.environ.get("GRASPD_TARGET", DEFAULT_TARGET))
