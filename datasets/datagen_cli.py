"""grasp-datagen: synthetic cluttered-scene datasets with grasp and graspness labels.

    grasp-datagen --out DIR --split {train,seen,similar,novel} --scenes N --views V --seed S
                  [--workers W] [--objects K] [--primitives Q] [--shaped R] [--household H]
                  [--points P] [--ycb DIR] [--no-noise] [--shard INDEX/COUNT]
    grasp-datagen merge --out DIR SHARD_DIR...
    grasp-datagen check DIR

Deterministic from the seed (scene i uses SeedSequence([seed, split, i])) and resumable:
objects already annotated and scenes marked COMPLETE are kept. Only the objects the scenes
draw are annotated. ``--shard INDEX/COUNT`` makes scenes i with i % COUNT == INDEX, the same
scenes an unsharded run makes, so shards run on separate machines (a Kubernetes Indexed
Job, docs/DEPLOY.md); ``merge`` joins their folders into the dataset one run would have
written, byte for byte, and ``check`` says whether a folder holds every scene and label.
Layout and keys: datasets.dataset_format.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

from tqdm import tqdm

from graspd.client.argtypes import add_version_flag, reports_os_errors
from graspd.client.files import ensure_writable
from graspd.datasets.dataset_format import (
    SPLITS,
    DatasetInfo,
    ObjectEntry,
    dataset_problems,
    default_ycb_dir,
    merge_shards,
    mesh_uri,
)
from graspd.datasets.generation import (
    DATAGEN_LABEL_POINTS,
    OBJECT_SET_SEED,
    DatagenConfig,
    SceneTiming,
    generate_scene,
    labellable,
)
from graspd.labels.annotation import AnnotationConfig
from graspd.labels.annotation_jobs import AnnotateJob, output_path, run_job
from graspd.labels.processes import run_jobs
from graspd.sim_client.objects import DEFAULT_PRIMITIVES, object_set
from graspd.sim_client.rendering import DepthNoise


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="grasp-datagen", description=__doc__.split("\n")[0])
    add_version_flag(parser)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--split", choices=SPLITS, required=True)
    parser.add_argument("--scenes", type=int, required=True)
    parser.add_argument("--views", type=int, default=8, help="camera views per scene")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--objects", type=int, default=None, help="size of the object pool (default all)")
    parser.add_argument("--primitives", type=int, default=DEFAULT_PRIMITIVES,
                        help="generated primitives in a train / seen pool, interleaved with random_urdfs")
    parser.add_argument("--shaped", type=int, default=0,
                        help="generated household shapes (bottles, cups, bowls, arcs, rings) in a "
                             "train / seen pool, interleaved with the primitives")
    parser.add_argument("--household", type=int, default=0,
                        help="household objects (graspd[household]): the held-in ones interleaved with the "
                             "generated objects of a train / seen pool; the held-out ones first in a "
                             "similar pool (--objects H: them alone)")
    parser.add_argument("--shard", type=shard_spec, default=(0, 1), metavar="INDEX/COUNT",
                        help="make only scenes i with i %% COUNT == INDEX (default 0/1: all)")
    parser.add_argument("--points", type=int, default=DATAGEN_LABEL_POINTS, help="label points per object")
    parser.add_argument("--ycb", type=Path, default=default_ycb_dir(), help="YCB folder (novel split)")
    parser.add_argument("--no-noise", action="store_true", help="render depth without the noise model")
    return parser.parse_args(argv)


def shard_spec(text: str) -> tuple[int, int]:
    """"INDEX/COUNT" with 0 <= INDEX < COUNT -> (INDEX, COUNT)."""
    try:
        index, count = (int(part) for part in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected INDEX/COUNT, e.g. 0/4, got {text!r}") from None
    if not 0 <= index < count:
        raise argparse.ArgumentTypeError(f"need 0 <= INDEX < COUNT, got {text!r}")
    return index, count


def extends_existing(root: Path, args: argparse.Namespace) -> str | None:
    """Why this run cannot continue the dataset already at root (None: it can, or there is
    none). Complete scenes are kept on a rerun, so a rerun must make the same scenes; it may
    add scenes but not drop any (dataset.json would then leave out their objects)."""
    if not (root / "dataset.json").is_file():
        return None
    info = DatasetInfo.load(root)
    for flag, held, asked in (("--split", info.split, args.split), ("--seed", info.seed, args.seed),
                              ("--views", info.views_per_scene, args.views)):
        if held != asked:
            return f"--out {root} holds a dataset of {flag} {held}, not {asked}: use another --out"
    if args.scenes < info.num_scenes:
        return (f"--scenes {args.scenes} is fewer than the {info.num_scenes} scenes --out {root} "
                "holds: pass at least as many (training reads a prefix with grasp-train --scenes)")
    return None


@reports_os_errors("grasp-datagen")
def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["merge"]:
        return merge_main(argv[1:])
    if argv[:1] == ["check"]:
        return check_main(argv[1:])
    args = parse_args(argv)
    if args.scenes < 1 or args.views < 1 or args.workers < 1:
        print("grasp-datagen: --scenes, --views and --workers must be >= 1", file=sys.stderr)
        return 2
    root: Path = args.out
    try:
        problem = extends_existing(root, args)
        if problem:
            print(f"grasp-datagen: {problem}", file=sys.stderr)
            return 2
        ensure_writable(root / "objects", "--out", directory=True)
        models = object_set(args.split, cache_dir=root / "objects" / "meshes", ycb_dir=args.ycb,
                            num_primitives=args.primitives, num_shaped=args.shaped,
                            num_household=args.household,
                            seed=OBJECT_SET_SEED, limit=args.objects)
    except (ValueError, FileNotFoundError) as err:
        print(f"grasp-datagen: {err}", file=sys.stderr)
        return 2
    models, skipped = labellable(models)
    for name, reason in skipped:
        print(f"grasp-datagen: leaving {name} out of the pool: {reason}", file=sys.stderr)
    if not models:
        print("grasp-datagen: no object of the pool has a usable mesh", file=sys.stderr)
        return 2
    noise = DepthNoise(enabled=not args.no_noise)
    config = DatagenConfig(root, args.split, args.scenes, args.views, args.seed, noise=noise)
    shard, shards = args.shard
    scene_ids = list(range(shard, args.scenes, shards))
    used = config.objects_used(models, scene_ids)
    annotation = AnnotationConfig(num_points=args.points)
    threads = 0 if args.workers == 1 else max(1, (os.cpu_count() or 1) // args.workers)
    jobs = [AnnotateJob(m.mesh, root / "objects", m.scale, annotation, threads, name=m.name) for m in used]
    for _ in tqdm(run_jobs(run_job, [(j,) for j in jobs], args.workers), total=len(jobs),
                  desc=f"annotating {len(used)} of {len(models)} objects", unit="obj"):
        pass
    DatasetInfo(
        split=args.split, seed=args.seed, views_per_scene=args.views, intrinsics=config.intrinsics,
        depth_noise=dataclasses.asdict(noise), annotation_config=annotation.to_json(),
        objects={m.name: ObjectEntry(mesh_uri(m.mesh, root, args.ycb), m.scale, m.source,
                                     str(output_path(Path("objects"), m.name))) for m in used},
        num_scenes=args.scenes).save(root)
    scenes = [(config, models, i) for i in scene_ids]
    timings: list[SceneTiming] = list(tqdm(run_jobs(generate_scene, scenes, args.workers), total=len(scenes),
                                           desc="scenes", unit="scene"))
    done = [t for t in timings if not t.skipped]
    frames = sum(t.frames for t in done)
    if frames:
        print(f"{len(done)} scenes, {frames} frames: {sum(t.seconds_total for t in done) / frames:.2f} s "
              f"per frame in all, {sum(t.seconds_labels for t in done) / frames:.2f} s per frame of labels")
    part = f", shard {shard}/{shards}: {len(scene_ids)} scenes" if shards > 1 else ""
    print(f"dataset: {root} ({args.split}, {args.scenes} scenes x {args.views} views{part})")
    return 0


def merge_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="grasp-datagen merge",
                                     description="join the folders of a sharded generation")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("shards", nargs="+", type=Path, metavar="SHARD_DIR")
    args = parser.parse_args(argv)
    try:
        info = merge_shards(args.shards, args.out)
    except (ValueError, FileNotFoundError) as err:
        print(f"grasp-datagen merge: {err}", file=sys.stderr)
        return 1
    print(f"dataset: {args.out} ({info.split}, {info.num_scenes} scenes, {len(info.objects)} objects)")
    return 0


def check_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="grasp-datagen check",
                                     description="does a dataset folder hold every scene and label?")
    parser.add_argument("root", type=Path)
    args = parser.parse_args(argv)
    try:
        problems = dataset_problems(args.root)
    except (ValueError, FileNotFoundError) as err:
        problems = [str(err)]
    for problem in problems:
        print(f"grasp-datagen check: {problem}", file=sys.stderr)
    if not problems:
        print(f"{args.root}: complete")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
