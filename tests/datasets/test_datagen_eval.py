"""grasp-datagen output, its determinism and resumption; grasp-eval's sanity anchors on it."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from graspd.datasets.dataset_format import (
    DatasetInfo,
    FrameRecord,
    SceneRecord,
    frame_path,
    merge_shards,
    scene_dir,
)
from graspd.datasets.generation import OBJECT_SET_SEED, DatagenConfig, generate_scene
from graspd.datasets.pipeline import DatasetRunConfig, RunRefusedError, dataset_check, generate_dataset
from graspd.datasets.samples import SampleConfig, SceneDataset
from graspd.evaluation.eval_cli import main as eval_main
from graspd.models.checkpoint_io import file_version
from graspd.models.collision_detector import COLLISION_THRESH
from graspd.models.decode import RANK_DISCOUNT
from graspd.sim_client.objects import object_set

from ..conftest import tiny_model_config


def test_dataset_layout_and_labels(tiny_dataset) -> None:
    info = DatasetInfo.load(tiny_dataset)
    assert info.split == "train" and info.num_scenes == 1 and info.views_per_scene == 2
    assert (scene_dir(tiny_dataset, 0) / "COMPLETE").is_file()
    scene = SceneRecord.load(scene_dir(tiny_dataset, 0))
    assert 1 <= len(scene.objects) <= 10
    frame = FrameRecord.load(frame_path(tiny_dataset, 0, 1))
    assert frame.depth.dtype == np.uint16 and frame.depth.shape == (480, 640)
    on = (frame.instance > 0) & (frame.depth > 0)  # dropped depth pixels have no point
    assert on.any() and (frame.label_point[on] >= 0).all()
    assert (frame.label_point[frame.instance == 0] == -1).all()
    assert float(frame.graspness.max()) == 1.0
    sample = SceneDataset(tiny_dataset, SampleConfig(num_points=2048))[0]
    assert sample["points"].shape == (2048, 3) and sample["objectness"].any()


def test_scene_generation_is_deterministic(tiny_dataset, tmp_path) -> None:
    shutil.copytree(tiny_dataset / "objects", tmp_path / "objects")  # reuse the annotations
    models = object_set("train", cache_dir=tmp_path / "objects" / "meshes", seed=OBJECT_SET_SEED, limit=3)
    generate_scene(DatagenConfig(tmp_path, "train", 1, 2, 0), models, 0)
    a = SceneRecord.load(scene_dir(tiny_dataset, 0))
    b = SceneRecord.load(scene_dir(tmp_path, 0))
    assert [o.name for o in a.objects] == [o.name for o in b.objects]
    for oa, ob in zip(a.objects, b.objects, strict=True):
        np.testing.assert_allclose(oa.T_world_obj, ob.T_world_obj, atol=1e-9)
    fa, fb = FrameRecord.load(frame_path(tiny_dataset, 0, 0)), FrameRecord.load(frame_path(tmp_path, 0, 0))
    np.testing.assert_array_equal(fa.depth, fb.depth)
    # A COMPLETE scene is skipped on a rerun.
    assert generate_scene(DatagenConfig(tmp_path, "train", 1, 2, 0), models, 0).skipped


def test_oracle_scores_far_above_random(tiny_dataset, tmp_path) -> None:
    assert eval_main(["--data", str(tiny_dataset), "--oracle", "--out", str(tmp_path / "o.json")]) == 0
    assert eval_main(["--data", str(tiny_dataset), "--random", "--out", str(tmp_path / "r.json")]) == 0
    oracle = json.loads((tmp_path / "o.json").read_text())
    random = json.loads((tmp_path / "r.json").read_text())
    assert oracle["frames"] == random["frames"] == 2
    assert oracle["AP"] > 3 * random["AP"] and oracle["AP"] > 20
    assert set(oracle["scale"]) == {"small", "medium", "large"}
    for report in (oracle, random):
        shares = [report["scale"][s]["grasp_share"] for s in ("small", "medium", "large")]
        assert all(0.0 <= v <= 1.0 for v in shares) and abs(sum(shares) - 1.0) < 1e-6


def test_saved_predictions_score_as_scored_live_in_both_layouts(tiny_dataset, tmp_path) -> None:
    """--predictions reads graspd's scene_XXXX/XXXX.npy and graspnet-baseline's (and GSNet's)
    scene_XXXX/<camera>/XXXX.npy; saved oracle grasps score exactly as --oracle does."""
    from graspd.evaluation.benchmark import SplitReader, oracle_grasps

    for frame in SplitReader(tiny_dataset).frames():
        grasps, scene, name = oracle_grasps(frame), f"scene_{frame.scene:04d}", f"{frame.frame:04d}.npy"
        for path in (tmp_path / "graspd" / scene / name, tmp_path / "baseline" / scene / "realsense" / name):
            path.parent.mkdir(parents=True, exist_ok=True)
            grasps.save_npy(path)
    reports = {}
    for name, extra in (("oracle", ["--oracle"]), ("graspd", ["--predictions", str(tmp_path / "graspd")]),
                        ("baseline", ["--predictions", str(tmp_path / "baseline")]),
                        ("camera", ["--predictions", str(tmp_path / "baseline"), "--camera", "realsense"])):
        assert eval_main(["--data", str(tiny_dataset), *extra, "--out", str(tmp_path / f"{name}.json")]) == 0
        reports[name] = json.loads((tmp_path / f"{name}.json").read_text())
    for name in ("graspd", "baseline", "camera"):
        assert reports[name]["AP"] == reports["oracle"]["AP"] and reports[name]["frames"] == 2, name
    (tmp_path / "baseline" / "scene_0000" / "kinect").mkdir()
    (tmp_path / "baseline" / "scene_0000" / "kinect" / "0000.npy").write_bytes(
        (tmp_path / "baseline" / "scene_0000" / "realsense" / "0000.npy").read_bytes())
    assert eval_main(["--data", str(tiny_dataset), "--predictions", str(tmp_path / "baseline"),
                      "--out", str(tmp_path / "x.json")]) == 2  # two cameras: --camera must say which


def test_grasp_eval_runs_a_checkpoint_with_and_without_gbs(tiny_dataset, tmp_path) -> None:
    import torch

    from graspd.models.checkpoint_io import save_checkpoint
    from graspd.models.network import GraspNetwork

    config = tiny_model_config("small", num_seeds=64)
    torch.manual_seed(0)
    ckpt = tmp_path / "small.pt"
    save_checkpoint(ckpt, "grasp", config.to_dict(), GraspNetwork(config).state_dict())
    for extra in ([], ["--balanced"], ["--balanced", "--segmentation", "ground-truth"]):
        out = tmp_path / f"report{len(extra)}.json"
        args = ["--data", str(tiny_dataset), "--checkpoint", str(ckpt), "--out", str(out), *extra]
        assert eval_main(args) == 0
        report = json.loads(out.read_text())
        assert report["frames"] == 2 and 0.0 <= report["AP"] <= 100.0
        assert ("+GBS(" in report["source"]) == bool(extra)
        if len(extra) == 3:
            assert report["source"].endswith("+GBS(ground-truth)")
        assert report["collision_thresh"] == COLLISION_THRESH
        assert report["checkpoint_version"] == file_version(ckpt)
    out = tmp_path / "gsnet_thresh.json"
    assert eval_main(["--data", str(tiny_dataset), "--checkpoint", str(ckpt), "--out", str(out),
                      "--collision-thresh", "0.01", "--num-seeds", "128", "--grasps-per-seed", "1"]) == 0
    report = json.loads(out.read_text())
    assert report["collision_thresh"] == 0.01 and report["num_seeds"] == 128
    assert report["grasps_per_seed"] == 1 and report["rank_discount"] == RANK_DISCOUNT
    for bad in (["--checkpoint", str(ckpt), "--collision-thresh", "-1"],
                ["--checkpoint", str(ckpt), "--num-seeds", "0"],
                ["--checkpoint", str(ckpt), "--rank-discount", "1.5"],
                ["--oracle", "--grasps-per-seed", "2"],
                ["--oracle", "--num-seeds", "128"]):  # a detector setting without the detector
        with pytest.raises(SystemExit) as exit_:
            eval_main(["--data", str(tiny_dataset), "--out", str(out), *bad])
        assert exit_.value.code == 2


def test_two_shards_merged_are_the_unsharded_dataset_byte_for_byte(tmp_path) -> None:
    def run(root, **settings) -> list[str]:
        config = DatasetRunConfig(root, "train", **{**common, **settings})
        return generate_dataset(config, warn=pytest.fail).summary_lines()  # no object left out

    common = dict(num_scenes=3, views=1, objects=3, points=30, seed=0)
    whole_lines = run(tmp_path / "whole")
    assert whole_lines[0].startswith("3 scenes, 3 frames: ")
    assert whole_lines[1] == f"dataset: {tmp_path / 'whole'} (train, 3 scenes x 1 views)"
    for index in (0, 1):
        lines = run(tmp_path / f"shard{index}", shard=(index, 2))
        assert lines[-1].endswith(f", shard {index}/2: {2 - index} scenes)")
    assert not (scene_dir(tmp_path / "shard0", 1)).exists()  # scene 1 is shard 1's
    assert dataset_check(tmp_path / "shard0") == ["1 of 3 scenes are not complete: 1"]
    merge_shards([tmp_path / "shard0", tmp_path / "shard1"], tmp_path / "merged")
    assert dataset_check(tmp_path / "merged") == []

    def files(root):
        return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}

    whole, merged = files(tmp_path / "whole"), files(tmp_path / "merged")
    assert sorted(whole) == sorted(merged)
    assert [str(p) for p in whole if whole[p] != merged[p]] == []
    # Only the objects the scenes draw are labelled.
    info = DatasetInfo.load(tmp_path / "whole")
    drawn = {o.name for i in range(3) for o in SceneRecord.load(scene_dir(tmp_path / "whole", i)).objects}
    assert drawn <= set(info.objects) and all((tmp_path / "whole" / e.annotation).is_file()
                                              for e in info.objects.values())
    # A rerun keeps the COMPLETE scenes (no seconds per frame: nothing made) and every file.
    assert run(tmp_path / "whole") == whole_lines[1:]
    assert files(tmp_path / "whole") == whole
    # It may add scenes, not drop any or make them otherwise.
    with pytest.raises(RunRefusedError, match="--scenes 2 is fewer than the 3 scenes"):
        run(tmp_path / "whole", num_scenes=2)
    with pytest.raises(RunRefusedError, match="holds a dataset of --seed 0, not 1"):
        run(tmp_path / "whole", seed=1)
    assert files(tmp_path / "whole") == whole


@pytest.mark.parametrize("flag, name", [("--shaped", "shaped_bottle_0000"),
                                        ("--large", "large_bottle_0024")])  # after the large scenes' 24
def test_generated_objects_enter_a_generated_dataset_with_labels(tmp_path, capsys, flag, name) -> None:
    from graspd.datasets.datagen_cli import main as datagen_main

    out = tmp_path / flag[2:]
    # A pool of one random_urdf and one generated object of the flag's kind (no primitives).
    assert datagen_main(["--out", str(out), "--split", "train", "--scenes", "1", "--views", "1", "--objects",
                         "2", "--primitives", "0", flag, "1", "--points", "30", "--seed", "0"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[-2].startswith("1 scenes, 1 frames: ")
    assert printed[-1] == f"dataset: {out} (train, 1 scenes x 1 views)"
    info = DatasetInfo.load(out)
    assert set(info.objects) == {"random_urdf_000", name}
    assert name in {o.name for o in SceneRecord.load(scene_dir(out, 0)).objects}
    with np.load(out / info.objects[name].annotation) as labels:
        assert labels["points"].shape == (30, 3) and (labels["mu"] > 0).any(axis=(1, 2, 3)).mean() > 0.5
    assert datagen_main(["check", str(out)]) == 0
    assert capsys.readouterr().out == f"{out}: complete\n"


def test_merge_refuses_shards_of_different_generations(tmp_path, capsys) -> None:
    from graspd.datasets.datagen_cli import main as datagen_main

    for name, seed, shard in (("a", 0, (0, 2)), ("b", 1, (1, 2))):
        config = DatasetRunConfig(tmp_path / name, "train", 2, views=1, seed=seed, objects=2, points=30,
                                  shard=shard)
        generate_dataset(config, warn=pytest.fail)
    shards = [str(tmp_path / "a"), str(tmp_path / "b")]
    assert datagen_main(["merge", "--out", str(tmp_path / "m"), *shards]) == 1
    assert "seed 1 differs" in capsys.readouterr().err


def test_a_label_point_count_below_one_is_a_one_line_flag_error(tmp_path, capsys) -> None:
    from graspd.datasets.datagen_cli import main as datagen_main

    with pytest.raises(SystemExit) as exit_:  # was a ValueError traceback from the annotation config
        datagen_main(["--out", str(tmp_path / "d"), "--split", "train", "--points", "0"])
    assert exit_.value.code == 2
    assert "argument --points: must be >= 1, got 0" in capsys.readouterr().err


def test_objects_without_a_usable_mesh_leave_the_pool() -> None:
    from graspd.datasets.generation import labellable
    from graspd.sim_client.objects import random_urdf_model

    good, broken = random_urdf_model(0), random_urdf_model(168)  # pybullet_data's 168.obj has no triangles
    usable, skipped = labellable([good, broken])
    assert usable == [good]
    assert [name for name, _ in skipped] == ["random_urdf_168"] and "no triangles" in skipped[0][1]


def test_a_disk_that_fills_mid_run_ends_in_one_line_and_leaves_no_half_file(tiny_disk, capsys) -> None:
    from graspd.datasets.datagen_cli import main as datagen_main

    out = tiny_disk / "data"
    code = datagen_main(["--out", str(out), "--split", "train", "--scenes", "1", "--views", "2",
                         "--objects", "3", "--points", "30", "--seed", "0"])
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 1 and last == "grasp-datagen: No space left on device", last
    assert not [p for p in tiny_disk.rglob("*") if ".partial" in p.name]  # atomic writes cleaned up
    assert not (out / "scenes" / "scene_0000" / "COMPLETE").exists()
