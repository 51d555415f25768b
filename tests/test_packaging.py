"""What a wheel of graspd carries besides code: the licence, type markers, a pinned linter, and
every command's --version from the package metadata."""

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


def test_every_command_reports_the_package_version():
    import importlib
    import io
    from contextlib import redirect_stdout

    version = PROJECT["project"]["version"]
    for name, target in PROJECT["project"]["scripts"].items():
        module, function = target.split(":")
        out = io.StringIO()
        with redirect_stdout(out):
            try:  # argparse exits; grasp-client's main turns that into its return code
                code = getattr(importlib.import_module(module), function)(["--version"])
            except SystemExit as done:
                code = done.code
        assert code in (0, None) and out.getvalue().split() == [name, version], (name, out.getvalue())


def test_the_wheel_carries_the_proto_and_every_package(tmp_path):
    """Clients in other languages generate their stubs from the installed graspd.proto."""
    import subprocess
    import sys
    import zipfile

    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                    "-w", str(tmp_path), str(REPO_ROOT)], check=True, capture_output=True, timeout=300)
    (wheel,) = tmp_path.glob("graspd-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        proto = archive.read("graspd/client/proto/graspd/v1/graspd.proto")
    assert proto == (REPO_ROOT / "protos" / "graspd" / "v1" / "graspd.proto").read_bytes()
    for package in PROJECT["tool"]["setuptools"]["packages"]:
        assert f"{package.replace('.', '/')}/__init__.py" in names, package
    sources = sorted((REPO_ROOT / "models").glob("*.cpp"))  # the network's CPU kernels build from them
    assert [s.name for s in sources] == ["cylinder_query.cpp", "kernel_map_conv.cpp"]
    for source in sources:
        assert f"graspd/models/{source.name}" in names
