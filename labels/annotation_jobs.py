"""Annotation jobs: one object's labels computed in a worker, or reused from a cached file
whose mesh hash and config match.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from graspd.client.render import render_grasps
from graspd.core.discretisation import NUM_VIEWS
from graspd.labels.annotation import GRASPNESS_MAX_MU, AnnotationConfig, ObjectAnnotation, annotate_object
from graspd.labels.object_mesh import ObjectMesh, load_object_mesh


@dataclass(frozen=True)
class AnnotateJob:
    mesh_path: Path
    out_dir: Path
    scale: float
    config: AnnotationConfig
    ray_threads: int = 0
    render: bool = False
    name: str | None = None  # output name; default: the mesh's object name


@dataclass(frozen=True)
class AnnotateResult:
    name: str
    path: Path
    seconds: float
    skipped: bool
    valid_fraction: float


def output_path(out_dir: Path, name: str) -> Path:
    return out_dir / f"{name}.npz"


def is_cached(path: Path, mesh_sha256: str, config_json: str) -> bool:
    """True when ``path`` already holds this mesh's labels under this config."""
    if not path.is_file():
        return False
    try:
        with np.load(path, allow_pickle=False) as f:
            return str(f["mesh_sha256"]) == mesh_sha256 and str(f["config"]) == config_json
    except (OSError, KeyError, ValueError):
        return False  # a foreign or damaged file is recomputed


def run_job(job: AnnotateJob, show_progress: bool = False) -> AnnotateResult:
    mesh = load_object_mesh(job.mesh_path, scale=job.scale, ray_threads=job.ray_threads)
    name = job.name or mesh.name
    path = output_path(job.out_dir, name)
    if is_cached(path, mesh.sha256, job.config.to_json()):
        if job.render:
            render_best_grasps(mesh, ObjectAnnotation.load(path), path.with_suffix(".png"))
        return AnnotateResult(name, path, 0.0, True, float("nan"))
    start = time.perf_counter()
    with tqdm(total=NUM_VIEWS, desc=name, unit="view", disable=not show_progress,
              leave=False) as bar:
        annotation = annotate_object(mesh, job.config, progress=bar.update)
    seconds = time.perf_counter() - start
    annotation.save(path)
    if job.render:
        render_best_grasps(mesh, annotation, path.with_suffix(".png"))
    valid = float(annotation.valid(max_mu=GRASPNESS_MAX_MU).mean())
    return AnnotateResult(name, path, seconds, False, valid)


DISPLAY_SPACING = 0.04  # metres between drawn grasps, whatever their rotation


def render_best_grasps(mesh: ObjectMesh, annotation: ObjectAnnotation, path: Path, top_k: int = 8) -> None:
    """PNG of the object's surface and its top_k best grasps, spread DISPLAY_SPACING apart."""
    best = annotation.grasps(max_mu=0.4).nms(DISPLAY_SPACING, np.pi).top_k(top_k)
    render_grasps(mesh.sample_surface(20000, seed=1), best, path, gripper=annotation.gripper)
