"""Shared fixtures: YCB meshes come from ../shared/ycb or $GRASPD_YCB_DIR, never from the repo."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def ycb_dir() -> Path | None:
    candidates = [os.environ.get("GRASPD_YCB_DIR"), REPO_ROOT.parent / "shared" / "ycb"]
    for candidate in candidates:
        if candidate and Path(candidate).is_dir():
            return Path(candidate)
    return None


@pytest.fixture(scope="session")
def ycb() -> Path:
    path = ycb_dir()
    if path is None:
        pytest.skip("YCB meshes not found: set GRASPD_YCB_DIR or place them in ../shared/ycb")
    return path


@pytest.fixture(scope="session", autouse=True)
def label_cache(tmp_path_factory):
    """Decoded object labels (training.label_store) go to a per-run directory, not ~/.cache."""
    with pytest.MonkeyPatch.context() as mp:
        path = tmp_path_factory.mktemp("label_cache")
        mp.setenv("GRASPD_LABEL_CACHE", str(path))
        yield path


@contextlib.contextmanager
def tmpfs(folder: Path, options: str) -> Iterator[Path]:
    """A real tmpfs mounted at ``folder`` (mounting needs root and CAP_SYS_ADMIN; elsewhere the
    tests that use one skip and say so)."""
    import subprocess

    folder.mkdir(parents=True, exist_ok=True)
    result = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)],
                            capture_output=True, text=True)
    if result.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({result.stderr.strip() or 'not root'}): "
                    "no full, small or read-only disk to test against")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], capture_output=True)


@pytest.fixture
def small_disks(tmp_path):
    """(a full folder, a read-only folder), on tmpfs."""
    with tmpfs(tmp_path / "full", "size=64k") as full, \
            tmpfs(tmp_path / "read-only", "size=64k,ro") as read_only:
        with open(full / "filler", "wb", buffering=0) as f:  # fill it: the next write gets ENOSPC
            try:
                while True:
                    f.write(b"\0" * 4096)
            except OSError:
                pass
        yield full, read_only


@pytest.fixture
def tiny_disk(tmp_path):
    """An empty 256 KiB folder, on tmpfs: a run that writes more fills it mid-way."""
    with tmpfs(tmp_path / "tiny", "size=256k") as folder:
        yield folder


@pytest.fixture
def one_torch_thread():
    """For suites that share 2 cores with other jobs, where 2 OpenMP threads stall up to 20x."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def ycb_mesh_path(ycb: Path, name: str) -> Path:
    return ycb / name / "google_16k" / "textured.obj"


def tiny_model_config(name: str = "tiny", num_seeds: int = 128, num_points: int = 4096):
    """A grasp network small enough to train in a test: a 32-d ResUNet, 8-sample grouping."""
    from graspd.models.backbone import ResUNetConfig
    from graspd.models.config import ModelConfig
    from graspd.models.grouping import GroupingConfig

    backbone = ResUNetConfig(out_channels=32, planes=(16, 16, 32, 32, 32, 32, 16, 16), init_channels=16)
    grouping = GroupingConfig(seed_dim=32, nsample=8, group_widths=(32, 32))
    return ModelConfig(name, backbone=backbone, grouping=grouping, num_seeds=num_seeds, num_points=num_points)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """A real grasp-datagen run: 1 scene x 2 views of 3 train objects at 30 label points."""
    from graspd.datasets.pipeline import DatasetRunConfig, generate_dataset

    root = tmp_path_factory.mktemp("tiny_dataset")
    config = DatasetRunConfig(root, "train", num_scenes=1, views=2, objects=3, points=30, seed=0)
    generate_dataset(config, warn=pytest.fail)
    return root


# The live-server fixtures, defined once for every folder that starts servers (server/, client/,
# sim_client/): imported last, since tests/live_server.py uses tiny_model_config above.
from .live_server import (  # noqa: E402, F401
    grasp_server,
    mtls_certs,
    self_signed,
    server_checkpoint,
    slow_checkpoint,
    start_server,
)
