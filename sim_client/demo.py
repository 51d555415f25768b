"""grasp-demo: the main job end to end. Start a grasp-server on the shipped models, build and
render a cluttered pybullet scene, detect grasps in its depth image through the SDK, write
a PNG of the top grasps and the JSON answer, print the ranking, stop the server.

    grasp-demo --out demo_out [--objects 8] [--seed 0] [--top-k 10] [--server HOST:PORT]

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

from graspd.client.camera import REALSENSE_D435, depth_to_points
from graspd.client.cli import grasp_table
from graspd.client.local_server import LocalServer
from graspd.client.render import render_grasps
from graspd.client.sdk import Detection, GraspClient, GraspdError
from graspd.sim_client.objects import random_urdf_ids, random_urdf_model
from graspd.sim_client.rendering import DepthNoise, apply_depth_noise, render_frame, sample_camera_poses
from graspd.sim_client.scene import SceneConfig, build_scene

SHOWN = 10  # grasps printed and drawn
WORKSPACE_HALF_SIZE = 0.2  # m: the scene builder drops objects within 0.15 m of the table centre


def render_scene(num_objects: int, seed: int) -> tuple[np.ndarray, np.ndarray, int]:
    """A settled pile of ``num_objects`` random_urdfs seen by a D435-like camera: noisy depth
    (H, W) float32 metres, the camera pose (4, 4, world <- camera) and the objects on the table."""
    rng = np.random.default_rng(seed)
    ids = rng.choice(random_urdf_ids("seen"), size=num_objects, replace=False)
    models = [random_urdf_model(int(i)) for i in ids]
    config = replace(SceneConfig(), min_objects=num_objects, max_objects=num_objects)
    with build_scene(models, config, seed=seed) as scene:
        T_world_cam = sample_camera_poses(1, rng, elevation_deg=(60.0, 75.0))[0]
        frame = render_frame(scene, REALSENSE_D435, T_world_cam)
        count = len(scene.objects)
    return apply_depth_noise(frame.depth, rng, DepthNoise()), T_world_cam, count


def table_workspace(T_world_cam: np.ndarray, half_size: float = WORKSPACE_HALF_SIZE) -> np.ndarray:
    """A camera-frame box (2, 3) around the table centre: the pile, not the far table edges."""
    centre = np.linalg.inv(T_world_cam)[:3, 3]  # the world origin, in the camera frame
    return np.stack([centre - half_size, centre + half_size])


def stage_line(detection: Detection, count: int = 6) -> str:
    slowest = sorted(detection.timings_ms.items(), key=lambda kv: -kv[1])[:count]
    return "slowest stages (ms): " + ", ".join(f"{k} {v:.0f}" for k, v in slowest)


def run_demo(client: GraspClient, out: Path, num_objects: int, seed: int, top_k: int) -> Detection:
    out.mkdir(parents=True, exist_ok=True)
    depth, T_world_cam, count = render_scene(num_objects, seed)
    workspace = table_workspace(T_world_cam)
    detection = client.detect_depth(depth, REALSENSE_D435, top_k=top_k, balanced=True, workspace=workspace,
                                    request_id=f"demo-seed-{seed}")
    points = depth_to_points(depth, REALSENSE_D435)[0]
    points = points[((points >= workspace[0]) & (points <= workspace[1])).all(axis=1)]
    render_grasps(points, detection.grasps[:SHOWN], out / "grasps.png")
    (out / "grasps.json").write_text(json.dumps(detection.to_json_dict(), indent=1))
    np.save(out / "depth.npy", depth)
    np.save(out / "camera_pose.npy", T_world_cam)
    print(f"scene: {count} objects on the table, {len(points)} depth points in the workspace")
    print(grasp_table(detection, SHOWN))
    print(stage_line(detection))
    return detection


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="grasp-demo", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("demo_out"))
    parser.add_argument("--objects", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--top-k", type=int, default=50)
    parser.add_argument("--server", default=None, help="a running server; default: start one here")
    parser.add_argument("--server-flag", action="append", default=[], metavar="FLAG",
                        help="extra grasp-server flag when starting one (repeat), "
                             "e.g. --server-flag=--device=cuda")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if args.objects < 1:
        print("grasp-demo: --objects must be >= 1", file=sys.stderr)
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
