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

Run as a script it records scenes of objects no grasp-sim kind holds, for fitting: the
generated large objects 24-47 (data/train-large's, which grasp-sim's large scenes leave out)
in the large layout, or pybullet_data's training random_urdfs in the pile layout:

    CANDIDATE_DUMP=runs/dump-large-train python tools/candidate_dump.py --pool large-train \\
        --object-friction 0.5 --rounds 20 --seed 1000 --out runs/sim-dump-large-train
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

from graspd.client.sdk import DEFAULT_TARGET, GraspClient
from graspd.core.files import cache_dir
from graspd.evaluation.sim_oracle import true_friction
from graspd.sim_client.benchmark import BenchmarkRun, run_benchmark
from graspd.sim_client.clutter_removal import OBJECT_CACHE_ENV, BenchmarkConfig
from graspd.sim_client.objects import (
    LARGE_SCENE_POOL,
    ObjectModel,
    large_model,
    random_urdf_ids,
    random_urdf_model,
)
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


POOLS = {  # name: (scene layout, the objects)
    "large-train": ("large", lambda: [large_model(LARGE_SCENE_POOL + i, cache_dir=cache_dir(
        OBJECT_CACHE_ENV, "sim-objects")) for i in range(LARGE_SCENE_POOL)]),
    "pile-train": ("pile", lambda: [random_urdf_model(i) for i in random_urdf_ids("train")]),
}


def main() -> None:
    parser = argparse.ArgumentParser(description="record a grasp-server's candidates on training scenes")
    parser.add_argument("--pool", choices=sorted(POOLS), required=True)
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--object-friction", type=float, default=None)
    parser.add_argument("--out", type=Path, required=True, help="the benchmark's report folder")
    args = parser.parse_args()
    layout, objects = POOLS[args.pool]
    models: list[ObjectModel] = objects()
    config = BenchmarkConfig(scenes=layout, object_friction=args.object_friction)
    run = BenchmarkRun(config, rounds=args.rounds, first_seed=args.seed, out=args.out, label=args.pool)
    print(run_benchmark(run, models, PLANNER).table, end="")


if __name__ == "__main__":
    main()
