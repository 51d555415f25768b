"""The benchmark end to end: a real grasp-server on the shipped erf-cpu, rendered pybullet scenes,
the Panda hand, the report; grasp-sim with a plugged-in planner; bad arguments."""

from __future__ import annotations

import json
import signal
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from graspd.client.local_server import LocalServer
from graspd.client.segments import Segment
from graspd.core.grasp_set import GraspSet
from graspd.models.shipped import SHIPPED_GRASP_CHECKPOINT
from graspd.sim_client.benchmark import BenchmarkRun, ServerSource, run_benchmark
from graspd.sim_client.clutter_removal import BenchmarkConfig, run_round, scene_models
from graspd.sim_client.grasp_execution import OUTCOMES
from graspd.sim_client.planners import VIEW_ID_STRIDE, Plan, merge_plans
from graspd.sim_client.sim_cli import main

from .toy_planner import highest_point

HERE = Path(__file__).parent


@pytest.fixture(scope="module")
def erf_server(tmp_path_factory) -> Iterator[LocalServer]:
    log = tmp_path_factory.mktemp("sim_server") / "server.log"
    server = LocalServer(["--checkpoint", str(SHIPPED_GRASP_CHECKPOINT), "--torch-threads", "1"], log=log,
                         env={"OMP_NUM_THREADS": "1"})
    try:
        server.wait_serving()
        yield server
    finally:
        server.stop(signal.SIGKILL)


def run_sim(out: Path, *args: str) -> dict:
    assert main(["--out", str(out), *args]) == 0
    return json.loads((out / "report.json").read_text())


def test_a_round_against_the_server_is_recorded_and_repeats_exactly(erf_server, tmp_path, capsys):
    models = scene_models("pile", None)

    def run_pile(out: Path) -> dict:
        run = BenchmarkRun(BenchmarkConfig(scenes="pile", max_attempts=3), rounds=1, first_seed=3, out=out)
        result = run_benchmark(run, models, ServerSource(target=erf_server.target))
        assert result.markdown_path.read_text().endswith(result.table)
        return json.loads(result.json_path.read_text())

    first = run_pile(tmp_path / "first")
    printed = capsys.readouterr().out
    (round_,) = first["rounds"]
    attempts = round_["attempts"]
    assert first["planner"] == "erf-cpu" and first["scenes"] == "pile" and len(round_["placed"]) >= 4
    assert 1 <= len(attempts) <= 3 and all(a["outcome"] in OUTCOMES for a in attempts)
    assert printed.count("pile seed 3 attempt") == len(attempts)
    executed = [a for a in attempts if a["grasp"] is not None]
    assert executed, "the shipped erf-cpu found no feasible grasp on a 6-object pile"
    for a in executed:
        assert 0 < a["grasp"]["width"] <= 0.08 and a["grasp"]["approach_angle_deg"] <= 60.0
        assert set(a["seconds"]) == {"render", "detect", "check", "physics"}
        assert a["detector_ms"]["total"] > 0
    summary = first["summary"]
    assert summary["attempts"] == len(executed)
    assert summary["sr"]["successes"] == sum(a["outcome"] == "success" for a in attempts)
    assert len(round_["removed"]) == summary["sr"]["successes"]
    assert "| erf-cpu | 1 |" in (tmp_path / "first" / "report.md").read_text()
    # The same seed: the same scene, observations, grasps and outcomes.
    second = run_pile(tmp_path / "second")
    strip = ("seconds", "detector_ms")
    assert [{k: v for k, v in a.items() if k not in strip} for a in second["rounds"][0]["attempts"]] == \
           [{k: v for k, v in a.items() if k not in strip} for a in attempts]


def test_a_plugged_in_planner_runs_without_a_server_and_films_its_attempts(tmp_path, monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(HERE))
    report = run_sim(tmp_path, "--scenes", "packed", "--rounds", "1", "--seed", "0", "--max-attempts", "2",
                     "--planner", "toy_planner:highest_point", "--video")
    printed = capsys.readouterr().out
    table, wrote = printed[printed.index("| planner |"):].rsplit("wrote ", 1)
    assert (tmp_path / "report.md").read_text().endswith(table)
    assert wrote == f"{tmp_path / 'report.json'} and {tmp_path / 'report.md'}\n"
    attempts = report["rounds"][0]["attempts"]
    assert report["planner"] == "toy_planner:highest_point" and len(attempts) >= 1
    gifs = sorted((tmp_path / "videos").glob("*.gif"))
    executed = [a for a in attempts if a["grasp"] is not None]
    assert len(gifs) == len(executed)
    for gif, a in zip(gifs, executed, strict=True):
        assert gif.name.endswith(f"attempt{a['attempt']:02d}-{a['outcome']}.gif")
        assert gif.read_bytes()[:6] == b"GIF89a"
        assert gif.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("args, message", [
    (["--rounds", "0"], "--rounds: must be >= 1"),
    (["--scenes", "small"], "--scenes small needs --ycb"),
    (["--scenes", "mixed", "--ycb", "/nonexistent/ycb"], "YCB directory not found"),
    (["--planner", "no_such_module_here:plan"], "cannot import"),
    (["--planner", "json"], "expected module:function"),
    (["--planner", "json:dumps", "--balanced"], "options of graspd's server"),
    (["--server", "localhost:1", "--checkpoint", "x.pt"], "not allowed with argument"),
    (["--max-angle", "0"], "max_approach_angle_deg must lie in (0, 180]"),
    (["--object-friction", "0"], "--object-friction: must be >= 0.01"),
])
def test_bad_arguments_exit_2_with_one_line(args, message, tmp_path, capsys):
    try:
        code = main(["--out", str(tmp_path), *args])
    except SystemExit as exit_:
        code = exit_.code
    err = capsys.readouterr().err
    assert code == 2 and message in err, err
    assert "Traceback" not in err


def test_object_friction_applies_to_every_object_of_the_settled_scene():
    """The layouts settle with each object's own friction (1 for random_urdfs); the grasps then
    meet the friction asked for."""
    models = scene_models("pile", None)

    def frictions(config: BenchmarkConfig) -> list[float]:
        """Each object's lateral friction at the round's first attempt."""
        seen: list[list[float]] = []

        def hook_factory(scene, attempt):
            seen.append([scene.client.getDynamicsInfo(o.body_id, -1)[1] for o in scene.objects])

        run_round("pile", 0, lambda observation: GraspSet(), models, config, hook_factory=hook_factory)
        assert seen
        return seen[0]

    asked = frictions(BenchmarkConfig(scenes="pile", objects=2, max_attempts=1, object_friction=0.5))
    assert all(f == pytest.approx(0.5) for f in asked)
    own = frictions(BenchmarkConfig(scenes="pile", objects=2, max_attempts=1))
    assert all(f == pytest.approx(1.0) for f in own)
    with pytest.raises(ValueError, match="object_friction"):
        BenchmarkConfig(object_friction=0.0)


def test_two_views_plan_on_both_cameras_and_keep_the_first_ones_observations():
    """With views=2 the planner sees the one-camera benchmark's observation and a second from the
    opposite side of the table; the hand executes a grasp chosen among both views' grasps."""
    models = scene_models("pile", None)
    seen: dict[int, list] = {1: [], 2: []}

    def recording(views: int):
        def plan(observation):
            seen[views].append(observation)
            return highest_point(observation)
        return plan

    records = {views: run_round("pile", 0, recording(views), models,
                                BenchmarkConfig(scenes="pile", objects=2, max_attempts=1, views=views))
               for views in (1, 2)}
    one, two = seen[1], seen[2]
    assert len(one) == 1 and len(two) == 2
    np.testing.assert_array_equal(two[0].depth, one[0].depth)  # the first camera, its noise unchanged
    np.testing.assert_array_equal(two[0].T_world_cam, one[0].T_world_cam)
    first, second = (o.T_world_cam[:3, 3] for o in two)
    np.testing.assert_allclose(second, [-first[0], -first[1], first[2]])  # opposite, as high
    assert not np.array_equal(two[1].depth, two[0].depth)
    attempt = records[2].attempts[0]
    assert attempt.candidates == 2 and attempt.outcome in OUTCOMES
    with pytest.raises(ValueError, match="views"):
        BenchmarkConfig(views=3)


def test_merged_plans_keep_each_grasps_segment():
    grasps = GraspSet.from_components(translations=np.zeros((2, 3)), rotations=np.tile(np.eye(3), (2, 1, 1)),
                                      widths=0.05, depths=0.01, object_ids=np.array([1, -1]))
    segment = Segment(1, 10, np.zeros(3), -np.ones(3), np.ones(3))
    merged = merge_plans([Plan(grasps, (segment,)), Plan(grasps, (segment,))])
    assert merged.grasps.object_ids.tolist() == [1, -1, 1 + VIEW_ID_STRIDE, -1]  # unknown stays unknown
    assert [s.id for s in merged.segments] == [1, 1 + VIEW_ID_STRIDE]
    single = Plan(grasps, (segment,))
    assert merge_plans([single]) is single


def test_large_scenes_drop_six_of_the_generated_large_objects(tmp_path, monkeypatch):
    monkeypatch.setenv("GRASPD_SIM_OBJECTS", str(tmp_path))
    models = scene_models("large", None)
    assert len(models) == 24 and all(m.name.startswith("large_") for m in models)
    record = run_round("large", 0, highest_point, models, BenchmarkConfig(scenes="large", max_attempts=1))
    # six dropped; a tall one that topples off the table leaves the scene, as in build_scene
    assert 0 < len(record.placed) <= 6 and record.attempts[0].outcome in OUTCOMES
    assert record.attempts[0].target_class in ("medium_large", None)
