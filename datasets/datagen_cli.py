"""grasp-datagen: synthetic cluttered-scene datasets with grasp and graspness labels.

    grasp-datagen --out DIR --split {train,seen,similar,novel} --scenes N --views V --seed S
                  [--workers W] [--objects K] [--primitives Q] [--shaped R] [--large L] [--household H]
                  [--points P] [--ycb DIR] [--no-noise] [--shard INDEX/COUNT]
    grasp-datagen merge --out DIR SHARD_DIR...
    grasp-datagen check DIR

Deterministic from the seed and resumable (datasets.pipeline). ``--shard INDEX/COUNT``
makes scenes i with i % COUNT == INDEX, the same scenes an unsharded run makes, so shards
run on separate machines (a Kubernetes Indexed Job, docs/DEPLOY.md); ``merge`` joins their
folders into the dataset one run would have written, byte for byte, and ``check`` says
whether a folder holds every scene and label. Layout and keys: datasets.dataset_format.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from graspd.client.argtypes import add_version_flag, at_least, reports_os_errors
from graspd.datasets.dataset_format import SPLITS, default_ycb_dir, merge_shards
from graspd.datasets.generation import DATAGEN_LABEL_POINTS
from graspd.datasets.pipeline import DatasetRunConfig, RunRefusedError, dataset_check, generate_dataset
from graspd.sim_client.objects import DEFAULT_PRIMITIVES

PROG = "grasp-datagen"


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
    parser.add_argument("--large", type=int, default=0,
                        help="generated large objects (bottles, boxes and cans of 8-25 cm; not those of "
                             "grasp-sim's large scenes) in a train / seen pool, interleaved with the others")
    parser.add_argument("--household", type=int, default=0,
                        help="household objects (graspd[household]): the held-in ones interleaved with the "
                             "generated objects of a train / seen pool; the held-out ones first in a "
                             "similar pool (--objects H: them alone)")
    parser.add_argument("--shard", type=shard_spec, default=(0, 1), metavar="INDEX/COUNT",
                        help="make only scenes i with i %% COUNT == INDEX (default 0/1: all)")
    parser.add_argument("--points", type=at_least(int, 1), default=DATAGEN_LABEL_POINTS,
                        help="label points per object")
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


@reports_os_errors(PROG)
def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["merge"]:
        return merge_main(argv[1:])
    if argv[:1] == ["check"]:
        return check_main(argv[1:])
    args = parse_args(argv)
    if args.scenes < 1 or args.views < 1 or args.workers < 1:
        print(f"{PROG}: --scenes, --views and --workers must be >= 1", file=sys.stderr)
        return 2
    config = DatasetRunConfig(
        root=args.out, split=args.split, num_scenes=args.scenes, views=args.views, seed=args.seed,
        workers=args.workers, objects=args.objects, primitives=args.primitives, shaped=args.shaped,
        large=args.large, household=args.household, shard=args.shard, points=args.points, ycb=args.ycb,
        noise=not args.no_noise)
    try:
        result = generate_dataset(config, warn=lambda message: print(f"{PROG}: {message}", file=sys.stderr))
    except RunRefusedError as err:
        print(f"{PROG}: {err}", file=sys.stderr)
        return 2
    for line in result.summary_lines():
        print(line)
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
    problems = dataset_check(args.root)
    for problem in problems:
        print(f"grasp-datagen check: {problem}", file=sys.stderr)
    if not problems:
        print(f"{args.root}: complete")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
