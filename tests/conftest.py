"""Shared fixtures: YCB meshes come from ../shared/ycb or $GRASPD_YCB_DIR, never from the repo."""

from __future__ import annotations

import os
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


def ycb_mesh_path(ycb: Path, name: str) -> Path:
    return ycb / name / "google_16k" / "textured.obj"
