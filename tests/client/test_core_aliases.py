"""The core modules' old paths under graspd.client stay importable, as the very same modules."""

from __future__ import annotations

import importlib
import pickle
import subprocess
import sys

import pytest

from graspd.core.gripper import GRASPNET_GRIPPER

CORE_MODULES = ["camera", "discretisation", "files", "grasp_set", "gripper", "plane", "workspace"]


@pytest.mark.parametrize("name", CORE_MODULES)
def test_an_old_module_path_is_the_core_module(name: str) -> None:
    old = importlib.import_module(f"graspd.client.{name}")
    new = importlib.import_module(f"graspd.core.{name}")
    assert old is new
    public = [attr for attr in vars(new) if not attr.startswith("_")]
    assert public and all(getattr(old, attr) is getattr(new, attr) for attr in public)


def test_old_from_imports_work_in_a_fresh_interpreter() -> None:
    """The first import of a process may be an old path (nothing else imported before it)."""
    code = ("from graspd.client.grasp_set import GraspSet\n"
            "from graspd.client import camera\n"
            "import graspd.client.gripper, graspd.core.grasp_set, graspd.core.camera, graspd.core.gripper\n"
            "assert GraspSet is graspd.core.grasp_set.GraspSet and camera is graspd.core.camera\n"
            "assert graspd.client.gripper.GripperSpec is graspd.core.gripper.GripperSpec\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_a_pickle_naming_an_old_module_path_loads() -> None:
    # Protocol 0 names the class's module as text, so the old path can be written in.
    old = pickle.dumps(GRASPNET_GRIPPER, protocol=0).replace(b"graspd.core.gripper", b"graspd.client.gripper")
    assert b"graspd.client.gripper" in old
    assert pickle.loads(old) == GRASPNET_GRIPPER
