"""Object annotation cost: seconds, MB on disk and peak memory per object.

    python bench/bench_annotation.py [--ycb DIR] [--points 1000] [--objects NAME ...]

Each object runs in a fresh process so its peak RSS is its own. Candidate grasps per object
= points x 300 views x 12 angles x 4 depths (14.4 M at 1000 points). Target:
<= 60 s per object at 1000 points on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import torch

from graspd.labels.annotation import GRASPNESS_MAX_MU, AnnotationConfig, annotate_object
from graspd.labels.object_mesh import load_object_mesh
from graspd.labels.processes import spawn_pool

DEFAULT_OBJECTS = ("011_banana", "006_mustard_bottle", "035_power_drill")


def annotate_one(mesh_path: Path, points: int) -> tuple[str, float, float, float, float]:
    mesh = load_object_mesh(mesh_path)
    start = time.perf_counter()
    annotation = annotate_object(mesh, AnnotationConfig(num_points=points))
    seconds = time.perf_counter() - start
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "a.npz"
        annotation.save(path)
        megabytes = path.stat().st_size / 1e6
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return mesh.name, seconds, megabytes, peak_mb, float(annotation.valid(GRASPNESS_MAX_MU).mean())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    shared_ycb = Path(__file__).resolve().parents[2] / "shared" / "ycb"
    default_ycb = os.environ.get("GRASPD_YCB_DIR", str(shared_ycb))
    parser.add_argument("--ycb", type=Path, default=Path(default_ycb))
    parser.add_argument("--points", type=int, default=1000)
    parser.add_argument("--objects", nargs="+", default=list(DEFAULT_OBJECTS))
    args = parser.parse_args()
    if not args.ycb.is_dir():
        print(f"YCB meshes not found at {args.ycb}: pass --ycb or set GRASPD_YCB_DIR", file=sys.stderr)
        return 2
    print(f"cores: {os.cpu_count()}, torch threads: {torch.get_num_threads()}, points: {args.points}, "
          f"candidate grasps per object: {args.points * 300 * 12 * 4 / 1e6:.1f} M")
    print(f"{'object':<22} {'seconds':>8} {'MB on disk':>11} {'peak RSS MB':>12} {'valid@0.8':>10}")
    for name in args.objects:
        mesh_path = args.ycb / name / "google_16k" / "textured.obj"
        with spawn_pool(1) as pool:
            obj, seconds, mb, peak, valid = pool.submit(annotate_one, mesh_path, args.points).result()
        print(f"{obj:<22} {seconds:>8.1f} {mb:>11.2f} {peak:>12.0f} {100 * valid:>9.2f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
