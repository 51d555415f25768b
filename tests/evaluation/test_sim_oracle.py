"""The benchmark's oracle: graspd's own labels at the true poses, through the same hand."""

from __future__ import annotations

import numpy as np
import pytest

from graspd.core.grasp_set import GraspSet
from graspd.evaluation.sim_oracle import OracleConfig, OraclePlanner, true_friction
from graspd.labels.annotation import AnnotationConfig
from graspd.sim_client.clutter_removal import BenchmarkConfig, build_round_scene, run_round
from graspd.sim_client.grasp_choice import approach_angles_deg
from graspd.sim_client.grasp_execution import SUCCESS
from graspd.sim_client.objects import primitive_model
from graspd.sim_client.observation import fixed_camera, observe
from graspd.sim_client.panda_hand import PANDA_MAX_OPENING
from graspd.sim_client.planners import TruthPlanner, load_planner


@pytest.fixture(scope="module")
def oracle(tmp_path_factory) -> OraclePlanner:
    config = OracleConfig(annotation=AnnotationConfig(num_points=60))
    return OraclePlanner(config, labels_dir=tmp_path_factory.mktemp("oracle-labels"))


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    return primitive_model(0, cache_dir=tmp_path_factory.mktemp("primitives"))


def test_the_oracle_proposes_label_grasps_on_the_object_at_its_true_pose(oracle, box):
    with build_round_scene("pile", 0, [box], 1) as scene:
        (placed,) = scene.objects
        observation, _ = observe(scene, fixed_camera(np.random.default_rng(0)), np.random.default_rng(1), "t")
        plan = oracle.plan_from_truth(observation, scene)
    grasps = plan.grasps
    assert 0 < len(grasps) <= oracle.config.top_k
    assert set(grasps.object_ids.astype(int)) == {placed.instance_id}
    assert (approach_angles_deg(grasps) <= oracle.config.max_approach_angle_deg + 1e-3).all()
    assert (grasps.widths <= PANDA_MAX_OPENING).all() and (np.diff(grasps.scores) <= 1e-6).all()
    # label grasp points lie on the box's surface, in the world frame
    centre = placed.T_world_obj[:3, 3]
    assert (np.linalg.norm(grasps.translations - centre, axis=1) < 0.05).all()
    (segment,) = plan.segments
    assert segment.id == placed.instance_id and np.linalg.norm(segment.centroid - centre) < 0.01


def test_the_oracle_clears_a_one_object_scene(oracle, box):
    record = run_round("pile", 0, oracle, [box], BenchmarkConfig(objects=1, max_attempts=3))
    assert record.ended_by == "cleared"
    assert [a.outcome for a in record.attempts][-1] == SUCCESS


def test_grasp_sim_finds_the_oracle_by_name_and_it_refuses_to_plan_without_the_truth():
    planner = load_planner("oracle")
    assert isinstance(planner, TruthPlanner)
    with pytest.raises(TypeError, match="true poses"):
        planner(None)


def test_true_friction_finds_the_oracles_grasps_sound_and_a_shifted_one_not(oracle, box):
    with build_round_scene("pile", 0, [box], 1) as scene:
        (placed,) = scene.objects
        observation, _ = observe(scene, fixed_camera(np.random.default_rng(0)), np.random.default_rng(1), "t")
        grasps = oracle.plan_from_truth(observation, scene).grasps
        mu, owner = true_friction(scene, grasps)
        # 20 cm up the approach's back, the fingers close on air
        lifted = GraspSet.from_components(
            translations=grasps.translations - 0.2 * grasps.approaches, rotations=grasps.rotations,
            widths=grasps.widths, depths=grasps.depths, scores=grasps.scores, heights=grasps.heights)
        missed, _ = true_friction(scene, lifted)
    assert (owner == placed.instance_id).all()
    assert (mu > 0).all() and (mu <= oracle.config.max_mu + 1e-6).all()
    assert (missed == 0).all()
