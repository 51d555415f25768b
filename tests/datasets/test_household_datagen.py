"""grasp-datagen --household: held-out household objects in a similar split, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from graspd.datasets.datagen_cli import main as datagen_main
from graspd.datasets.dataset_format import DatasetInfo, SceneRecord, scene_dir

pytest.importorskip("envpool_assets_mujoco_large", reason="household objects need "
                    "envpool-assets-mujoco-large: pip install 'graspd[household]'")


def test_a_similar_split_of_held_out_household_objects_alone(tmp_path) -> None:
    out = tmp_path / "similar-household"
    # Seed 4's first scene holds 2 objects: a quick one to simulate and label.
    assert datagen_main(["--out", str(out), "--split", "similar", "--scenes", "1", "--views", "1",
                         "--objects", "1", "--household", "1", "--points", "20", "--seed", "4"]) == 0
    info = DatasetInfo.load(out)
    assert list(info.objects) == ["household_cup"]
    entry = info.objects["household_cup"]
    # The mesh lives in the dataset's own cache, so the folder moves as a whole.
    assert entry.source == "household" and entry.mesh == "objects/meshes/household_v1/household_cup.obj"
    assert [o.name for o in SceneRecord.load(scene_dir(out, 0)).objects] == ["household_cup"] * 2
    with np.load(out / entry.annotation) as labels:
        assert labels["points"].shape == (20, 3) and (labels["mu"] > 0).any()
    assert datagen_main(["check", str(out)]) == 0


@pytest.mark.parametrize(("split", "household", "message"), [
    ("novel", "1", "split 'novel' is YCB alone"),
    ("similar", "6", "split 'similar' has 5 household objects"),
    ("train", "25", "split 'train' has 24 household objects"),
])
def test_household_counts_a_split_lacks_are_refused(tmp_path, capsys, split, household, message) -> None:
    argv = ["--out", str(tmp_path / "d"), "--split", split, "--scenes", "1", "--household", household,
            "--ycb", str(tmp_path)]
    assert datagen_main(argv) == 2
    assert message in capsys.readouterr().err
