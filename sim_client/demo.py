"""grasp-demo: the main job end to end. Start a grasp-server on the shipped models, build and
render a cluttered pybullet scene, detect grasps in its depth image through the SDK, write
a PNG of the top grasps and the JSON answer, print the ranking, then execute the best
feasible grasp with a floating Panda hand and say whether the object came up (before /
after pictures and a GIF), and stop the server.

    grasp-demo --out demo_out [--objects 8] [--seed 0] [--top-k 50] [--server HOST:PORT]

With --server the demo uses a running server instead of starting one. Objects come from
pybullet_data's random_urdfs (the "seen" pool), so the demo needs no downloaded data.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from graspd.client.argtypes import add_version_flag, reports_os_errors
from graspd.client.formatting import grasp_table
from graspd.client.local_server import LocalServer
from graspd.client.render import render_grasps
from graspd.client.sdk import Detection, GraspClient, GraspdError
from graspd.core.files import atomic_output, ensure_writable, write_text_atomic
from graspd.sim_client.grasp_choice import choose_grasp
from graspd.sim_client.grasp_execution import SUCCESS, execute_grasp
from graspd.sim_client.hand_collision import HandCollisionChecker
from graspd.sim_client.objects import random_urdf_ids, random_urdf_model
from graspd.sim_client.observation import Observation, fixed_camera, observe
from graspd.sim_client.scene import Scene, SceneConfig, build_scene
from graspd.sim_client.video import AttemptVideo, save_png

SHOWN = 10  # grasps printed and drawn


def stage_line(detection: Detection, count: int = 6) -> str:
    slowest = sorted(detection.timings_ms.items(), key=lambda kv: -kv[1])[:count]
    return "slowest stages (ms): " + ", ".join(f"{k} {v:.0f}" for k, v in slowest)


def demo_observation(scene_objects: int, seed: int) -> tuple[Scene, Observation]:
    """The demo's settled pile of random_urdfs ("seen" pool) and its noisy D435-like view; the
    caller closes the scene."""
    rng = np.random.default_rng(seed)
    ids = rng.choice(random_urdf_ids("seen"), size=scene_objects, replace=False)
    models = [random_urdf_model(int(i)) for i in ids]
    config = replace(SceneConfig(), min_objects=scene_objects, max_objects=scene_objects)
    scene = build_scene(models, config, seed=seed)
    return scene, observe(scene, fixed_camera(rng), rng, f"demo-seed-{seed}")[0]


def run_demo(client: GraspClient, out: Path, num_objects: int, seed: int, top_k: int) -> Detection:
    """Detect on a rendered pile, draw and save the answer, execute the best feasible grasp."""
    out.mkdir(parents=True, exist_ok=True)
    scene, observation = demo_observation(num_objects, seed)
    with scene:
        T_world_cam = observation.T_world_cam
        detection = client.detect_depth(observation.depth, observation.intrinsics, top_k=top_k, balanced=True,
                                        workspace=observation.workspace, camera_to_world=T_world_cam,
                                        request_id=observation.label, return_objects=True)
        points = observation.points_camera()
        camera_grasps = detection.grasps.transformed(np.linalg.inv(T_world_cam))
        render_grasps(points, camera_grasps[:SHOWN], out / "grasps.png")
        write_text_atomic(out / "grasps.json", json.dumps(detection.to_json_dict(), indent=1))
        for name, array in (("depth.npy", observation.depth), ("camera_pose.npy", T_world_cam)):
            with atomic_output(out / name) as tmp:
                np.save(tmp, array)
        print(f"scene: {len(scene.objects)} objects on the table, {len(points)} depth points in the "
              "workspace")
        print(grasp_table(detection, SHOWN))
        print(stage_line(detection))
        execute_best(scene, observation, detection, out)
    return detection


def execute_best(scene: Scene, observation: Observation, detection: Detection, out: Path) -> None:
    """The Panda hand executes the best grasp that passes the reach, width and fcl checks."""
    choice = choose_grasp(detection.grasps, HandCollisionChecker.from_observations([observation]),
                          segments=detection.objects)
    if choice.index is None:
        print(f"no feasible grasp for the Panda hand among {len(detection.grasps)} "
              f"(rejected: {choice.rejected})")
        return
    grasp = detection.grasps[choice.index]
    video = AttemptVideo(scene)
    save_png(out / "before.png", video.frames[0])
    result = execute_grasp(scene, choice.T_world_hand, choice.opening, hook=video)
    save_png(out / "after.png", video.frames[-1])
    video.save(out / "grasp.gif")
    verdict = "the object came up" if result.outcome == SUCCESS else "the object did not come up"
    print(f"executed grasp {choice.index + 1} (score {grasp.scores[0]:.3f}, width {grasp.widths[0]:.3f} m) "
          f"with the Panda hand: {result.outcome}, {verdict}; pictures: {out / 'before.png'}, "
          f"{out / 'after.png'}, {out / 'grasp.gif'}")


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="grasp-demo", description=__doc__.split("\n")[0])
    add_version_flag(parser)
    parser.add_argument("--out", type=Path, default=Path("demo_out"))
    parser.add_argument("--objects", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--top-k", type=int, default=50)
    parser.add_argument("--server", default=None, help="a running server; default: start one here")
    parser.add_argument("--server-flag", action="append", default=[], metavar="FLAG",
                        help="extra grasp-server flag when starting one (repeat), "
                             "e.g. --server-flag=--device=cuda")
    return parser.parse_args(argv)


@reports_os_errors("grasp-demo")
def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if args.objects < 1:
        print("grasp-demo: --objects must be >= 1", file=sys.stderr)
        return 2
    try:
        ensure_writable(args.out, "--out", directory=True)
    except ValueError as err:
        print(f"grasp-demo: {err}", file=sys.stderr)
        return 2
    server = None
    target = args.server
    if target is None:
        args.out.mkdir(parents=True, exist_ok=True)
        server = LocalServer(args.server_flag, log=args.out / "server.log")
        print(f"starting grasp-server on {server.target} (log: {server.log})")
    try:
        if server is not None:
            server.wait_serving()
            target = server.target
        with GraspClient(target, timeout=120.0) as client:
            run_demo(client, args.out, args.objects, args.seed, args.top_k)
    except (GraspdError, RuntimeError, TimeoutError) as err:
        print(f"grasp-demo: {err}", file=sys.stderr)
        return 1
    finally:
        if server is not None:
            print(f"grasp-server stopped (exit code {server.stop()})")
    print(f"wrote {args.out / 'grasps.png'} and {args.out / 'grasps.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
