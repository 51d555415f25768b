"""grasp-annotate: dense force-closure grasp labels for object meshes, one .npz per object.

    grasp-annotate MESH... --out DIR [--points P] [--workers W] [--gripper graspnet|panda]

MESH: .obj/.ply/.stl (metres, or use --scale) or a URDF (its first visual mesh and scale).
Output DIR/<object>.npz, keys documented in graspd.labels.annotation.ObjectAnnotation.
An object whose file holds the same mesh hash and config is skipped, so a rerun resumes.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from tqdm import tqdm

from graspd.client.argtypes import add_version_flag, reports_os_errors
from graspd.core.files import ensure_writable
from graspd.core.gripper import GRIPPERS
from graspd.labels.annotation import AnnotationConfig
from graspd.labels.annotation_jobs import AnnotateJob, AnnotateResult, run_job
from graspd.labels.processes import run_jobs


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="grasp-annotate", description=__doc__.split("\n")[0])
    add_version_flag(parser)
    parser.add_argument("meshes", nargs="+", type=Path, metavar="MESH")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--points", type=int, default=1000, help="label points per object")
    parser.add_argument("--workers", type=int, default=1, help="objects annotated in parallel")
    parser.add_argument("--scale", type=float, default=1.0, help="mesh units to metres")
    parser.add_argument("--gripper", choices=sorted(GRIPPERS), default="graspnet")
    parser.add_argument("--seed", type=int, default=0, help="label point sampling seed")
    parser.add_argument("--render", action="store_true",
                        help="also draw the best grasps of each object to DIR/<object>.png")
    return parser.parse_args(argv)


@reports_os_errors("grasp-annotate")
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    missing = [str(m) for m in args.meshes if not m.is_file()]
    if missing:
        print(f"grasp-annotate: mesh file not found: {', '.join(missing)}", file=sys.stderr)
        return 2
    if args.workers < 1:
        print("grasp-annotate: --workers must be >= 1", file=sys.stderr)
        return 2
    try:
        config = AnnotationConfig(num_points=args.points, gripper=GRIPPERS[args.gripper], seed=args.seed)
        ensure_writable(args.out, "--out", directory=True)
    except ValueError as err:
        print(f"grasp-annotate: {err}", file=sys.stderr)
        return 2
    # Parallel workers split the cores between their ray casters.
    threads = 0 if args.workers == 1 else max(1, (os.cpu_count() or 1) // args.workers)
    jobs = [AnnotateJob(m, args.out, args.scale, config, threads, args.render) for m in args.meshes]
    in_process = args.workers == 1  # one object's own progress bar then, none from workers
    results, failures = [], 0
    outcomes = run_jobs(annotate_or_refuse, [(job, in_process) for job in jobs], args.workers)
    for outcome in tqdm(outcomes, total=len(jobs), desc="objects", unit="obj",
                        disable=in_process and len(jobs) == 1):
        if isinstance(outcome, AnnotateResult):
            results.append(outcome)
        else:
            failures += 1
            print(f"grasp-annotate: {outcome}", file=sys.stderr)
    _report(results)
    return 1 if failures else 0


def annotate_or_refuse(job: AnnotateJob, show_progress: bool) -> AnnotateResult | str:
    """The job's result, or why its mesh was refused: one bad mesh does not stop the others."""
    try:
        return run_job(job, show_progress)
    except (ValueError, OSError) as err:
        return f"{job.mesh_path}: {err}"


def _report(results: list[AnnotateResult]) -> None:
    for r in results:
        if r.skipped:
            print(f"{r.name}: cached {r.path}")
        else:
            size_mb = r.path.stat().st_size / 1e6
            print(f"{r.name}: {r.seconds:.1f} s, {size_mb:.1f} MB, "
                  f"valid at mu<=0.8: {100 * r.valid_fraction:.2f}% of bins -> {r.path}")


if __name__ == "__main__":
    sys.exit(main())

