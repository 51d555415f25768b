"""The dataset run of grasp-datagen: the drawn objects' labels first, then the scenes and frames.

Deterministic from the seed (scene i uses SeedSequence([seed, split, i])) and resumable:
objects already annotated and scenes marked COMPLETE are kept. Only the objects the scenes
draw are annotated. A shard (INDEX, COUNT) makes scenes i with i % COUNT == INDEX, the same
scenes an unsharded run makes; ``dataset_format.merge_shards`` joins them.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from graspd.core.files import ensure_writable
from graspd.datasets.dataset_format import SPLITS, DatasetInfo, ObjectEntry, dataset_problems, mesh_uri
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
from graspd.sim_client.objects import DEFAULT_PRIMITIVES, ObjectModel, object_set
from graspd.sim_client.rendering import DepthNoise


class RunRefusedError(ValueError):
    """The run cannot start: the folder holds another dataset, or the pool cannot be made."""


@dataclass(frozen=True)
class DatasetRunConfig:
    """One grasp-datagen run: where, which split and scenes, and the object pool they draw from.
    objects: the pool's size (None: all); primitives, shaped, large, household: how many of each kind
    the pool holds (sim_client.objects.object_set); shard: (INDEX, COUNT)."""

    root: Path
    split: str
    num_scenes: int
    views: int = 8
    seed: int = 0
    workers: int = 1
    objects: int | None = None
    primitives: int = DEFAULT_PRIMITIVES
    shaped: int = 0
    large: int = 0
    household: int = 0
    shard: tuple[int, int] = (0, 1)
    points: int = DATAGEN_LABEL_POINTS
    ycb: Path | None = None
    noise: bool = True

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"DatasetRunConfig.split must be one of {SPLITS}, got {self.split!r}")
        if min(self.num_scenes, self.views, self.workers) < 1:
            raise ValueError("DatasetRunConfig: num_scenes, views and workers must be >= 1, got "
                             f"{self.num_scenes}, {self.views} and {self.workers}")
        index, count = self.shard
        if not 0 <= index < count:
            raise ValueError(f"DatasetRunConfig.shard needs 0 <= INDEX < COUNT, got {self.shard}")

    @property
    def scene_ids(self) -> list[int]:
        """The scenes this run (its shard) makes."""
        index, count = self.shard
        return list(range(index, self.num_scenes, count))


@dataclass(frozen=True)
class DatasetRunResult:
    config: DatasetRunConfig
    timings: list[SceneTiming]

    def summary_lines(self) -> list[str]:
        """The closing lines: seconds per frame of the scenes made now (none when all were
        kept), then the dataset and its size."""
        done = [t for t in self.timings if not t.skipped]
        frames = sum(t.frames for t in done)
        lines = []
        if frames:
            total, labels = (sum(t.seconds_total for t in done), sum(t.seconds_labels for t in done))
            lines.append(f"{len(done)} scenes, {frames} frames: {total / frames:.2f} s per frame in all, "
                         f"{labels / frames:.2f} s per frame of labels")
        c = self.config
        index, count = c.shard
        part = f", shard {index}/{count}: {len(c.scene_ids)} scenes" if count > 1 else ""
        lines.append(f"dataset: {c.root} ({c.split}, {c.num_scenes} scenes x {c.views} views{part})")
        return lines


def extends_existing(config: DatasetRunConfig) -> str | None:
    """Why this run cannot continue the dataset already at its root (None: it can, or there is
    none). Complete scenes are kept on a rerun, so a rerun must make the same scenes; it may
    add scenes but not drop any (dataset.json would then leave out their objects)."""
    root = config.root
    if not (root / "dataset.json").is_file():
        return None
    info = DatasetInfo.load(root)
    for flag, held, asked in (("--split", info.split, config.split), ("--seed", info.seed, config.seed),
                              ("--views", info.views_per_scene, config.views)):
        if held != asked:
            return f"--out {root} holds a dataset of {flag} {held}, not {asked}: use another --out"
    if config.num_scenes < info.num_scenes:
        return (f"--scenes {config.num_scenes} is fewer than the {info.num_scenes} scenes --out {root} "
                "holds: pass at least as many (training reads a prefix with grasp-train --scenes)")
    return None


def object_pool(config: DatasetRunConfig, warn: Callable[[str], None]) -> list[ObjectModel]:
    """The pool the scenes draw from, its meshes cached under the root; ``warn`` hears of each
    object left out. Raises RunRefusedError where the run cannot start."""
    try:
        problem = extends_existing(config)
        if problem:
            raise RunRefusedError(problem)
        ensure_writable(config.root / "objects", "--out", directory=True)
        models = object_set(config.split, cache_dir=config.root / "objects" / "meshes", ycb_dir=config.ycb,
                            num_primitives=config.primitives, num_shaped=config.shaped,
                            num_large=config.large, num_household=config.household, seed=OBJECT_SET_SEED,
                            limit=config.objects)
    except (ValueError, FileNotFoundError) as err:
        raise RunRefusedError(str(err)) from err
    models, skipped = labellable(models)
    for name, reason in skipped:
        warn(f"leaving {name} out of the pool: {reason}")
    if not models:
        raise RunRefusedError("no object of the pool has a usable mesh")
    return models


def generate_dataset(config: DatasetRunConfig, warn: Callable[[str], None]) -> DatasetRunResult:
    """Phase 1: annotate the objects this run's scenes draw; phase 2: make its scenes (those
    already COMPLETE are skipped). dataset.json is written between the two."""
    models = object_pool(config, warn)
    root = config.root
    noise = DepthNoise(enabled=config.noise)
    scene_config = DatagenConfig(root, config.split, config.num_scenes, config.views, config.seed,
                                 noise=noise)
    used = scene_config.objects_used(models, config.scene_ids)
    annotation = AnnotationConfig(num_points=config.points)
    # Ray casting: each worker process its share of the cores, a lone worker all of them (0).
    threads = 0 if config.workers == 1 else max(1, (os.cpu_count() or 1) // config.workers)
    jobs = [AnnotateJob(m.mesh, root / "objects", m.scale, annotation, threads, name=m.name) for m in used]
    for _ in tqdm(run_jobs(run_job, [(j,) for j in jobs], config.workers), total=len(jobs),
                  desc=f"annotating {len(used)} of {len(models)} objects", unit="obj"):
        pass
    DatasetInfo(
        split=config.split, seed=config.seed, views_per_scene=config.views,
        intrinsics=scene_config.intrinsics, depth_noise=dataclasses.asdict(noise),
        annotation_config=annotation.to_json(),
        objects={m.name: ObjectEntry(mesh_uri(m.mesh, root, config.ycb), m.scale, m.source,
                                     str(output_path(Path("objects"), m.name))) for m in used},
        num_scenes=config.num_scenes).save(root)
    scenes = [(scene_config, models, i) for i in config.scene_ids]
    timings = list(tqdm(run_jobs(generate_scene, scenes, config.workers), total=len(scenes),
                        desc="scenes", unit="scene"))
    return DatasetRunResult(config, timings)


def dataset_check(root: Path) -> list[str]:
    """What keeps ``root`` from being a whole dataset (``dataset_problems``), an unreadable
    dataset.json included; empty when complete."""
    try:
        return dataset_problems(root)
    except (ValueError, FileNotFoundError) as err:
        return [str(err)]
