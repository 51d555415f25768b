"""graspd.core is numpy only: importing it pulls in none of the heavy or networked libraries."""

from __future__ import annotations

import json
import subprocess
import sys

CORE_MODULES = ["camera", "discretisation", "files", "grasp_set", "gripper", "plane", "transforms",
                "workspace"]
FORBIDDEN = ["torch", "open3d", "grpc", "pybullet", "graspd.client"]


def test_importing_graspd_core_loads_no_torch_open3d_grpc_pybullet_or_client() -> None:
    code = ("import importlib, json, sys\n"
            f"for name in {CORE_MODULES!r}:\n"
            "    importlib.import_module('graspd.core.' + name)\n"
            "print(json.dumps(sorted(sys.modules)))\n")
    done = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                          timeout=60)
    loaded = json.loads(done.stdout)
    assert {f"graspd.core.{name}" for name in CORE_MODULES} <= set(loaded)
    assert "numpy" in loaded
    assert [m for m in loaded if any(m == f or m.startswith(f + ".") for f in FORBIDDEN)] == []
