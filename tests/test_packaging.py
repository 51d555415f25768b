"""What a wheel of graspd carries besides code: the licence, type markers, a pinned linter."""

from __future__ import annotations

import tomllib

from .conftest import REPO_ROOT

PROJECT = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())


def test_the_licence_file_is_the_declared_one():
    assert PROJECT["project"]["license"] == "MIT"
    assert (REPO_ROOT / "LICENSE").read_text().startswith("MIT License")


def test_every_package_ships_a_py_typed_marker():
    setuptools = PROJECT["tool"]["setuptools"]
    for package, folder in setuptools["package-dir"].items():
        assert (REPO_ROOT / folder / "py.typed").is_file(), folder
        assert "py.typed" in setuptools["package-data"][package], package


def test_the_linter_is_pinned_so_ci_and_developers_agree():
    dev = PROJECT["project"]["optional-dependencies"]["dev"]
    assert any(d.startswith("ruff==") for d in dev), dev
