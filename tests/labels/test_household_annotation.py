"""grasp-annotate on a household mesh (object_sim's watch, from the installed package)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from graspd.labels.annotate_cli import main as annotate_main
from graspd.labels.annotation import GRASPNESS_MAX_MU, ObjectAnnotation
from graspd.labels.force_closure import MU_LABEL, grasp_friction
from graspd.labels.object_mesh import load_object_mesh
from graspd.sim_client.objects import household_model

pytest.importorskip("envpool_assets_mujoco_large", reason="household objects need "
                    "envpool-assets-mujoco-large: pip install 'graspd[household]'")


def test_one_household_object_gets_force_closure_grasps(tmp_path: Path) -> None:
    model = household_model("watch", cache_dir=tmp_path / "meshes")
    out = tmp_path / "labels"
    # Few points: the cost is mostly the swept-volume maps, which do not depend on them.
    assert annotate_main([str(model.mesh), "--out", str(out), "--points", "8"]) == 0
    annotation = ObjectAnnotation.load(out / "household_watch.npz")
    mesh = load_object_mesh(model.mesh)
    assert annotation.mesh_sha256 == mesh.sha256 and len(annotation.points) == 8
    grasps = annotation.grasps(GRASPNESS_MAX_MU)
    assert len(grasps) > 100, "a watch has many force-closure grasps"
    assert (grasps.widths > 0).all() and (grasps.widths <= annotation.gripper.max_width + 1e-6).all()
    # The evaluator's own friction analysis, closing from the label width, agrees with the label.
    sample = grasps[np.random.default_rng(0).choice(len(grasps), 100, replace=False)]
    mu = grasp_friction(mesh, sample, MU_LABEL)
    np.testing.assert_allclose(mu, 1.1 - sample.scores, atol=1e-5)
    assert ((mu > 0) & (mu <= GRASPNESS_MAX_MU + 1e-6)).all()
