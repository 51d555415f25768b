"""Grasp planners for the simulated benchmark: plain callables ``(Observation) -> GraspSet``.

A planner gets one ``graspd.sim_client.observation.Observation`` (noisy depth in metres,
intrinsics, ``T_world_cam`` and a camera-frame workspace box) and returns grasps in the
**world** frame (GraspNet grasp frame: x approach, y closing), ranked or not: the client
executes the best-scored one that passes its reach, width and collision filters. graspd
itself is ``ServerPlanner`` (a grasp-server through the SDK); any other detector plugs in
as ``--planner module:function`` with that signature. A benchmark instrument that needs
the simulator's true state (the oracle of ``graspd.evaluation.sim_oracle``) implements
``TruthPlanner``: the client then calls ``plan_from_truth(observation, scene)`` instead.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Protocol, runtime_checkable

from graspd.client.sdk import GraspClient
from graspd.client.segments import Segment
from graspd.core.grasp_set import OBJECT_ID, GraspSet
from graspd.sim_client.observation import Observation
from graspd.sim_client.panda_hand import PANDA_MAX_OPENING
from graspd.sim_client.scene import Scene


@dataclass(frozen=True)
class Plan:
    """A planner's answer: world-frame grasps and, where it segments, the objects they are on."""

    grasps: GraspSet
    segments: tuple[Segment, ...] = ()


Planner = Callable[[Observation], "GraspSet | Plan"]
SERVER_TOP_K = 100  # grasps asked for: enough that some survive the reach and collision filters
# Built-in planners that live outside graspd.sim_client (they need more than the SDK).
PLANNER_ALIASES = {"oracle": "graspd.evaluation.sim_oracle:ORACLE"}


@runtime_checkable
class TruthPlanner(Protocol):
    """A planner that reads the simulator's scene (true poses): only a benchmark can run it."""

    def plan_from_truth(self, observation: Observation, scene: Scene) -> GraspSet | Plan: ...


def as_plan(answer: GraspSet | Plan) -> Plan:
    """A planner's answer as a Plan (a plain GraspSet has no segments)."""
    return answer if isinstance(answer, Plan) else Plan(answer)


VIEW_ID_STRIDE = 1000  # the k-th view's segment ids move up by k strides (a view holds far fewer)


def merge_plans(plans: Sequence[Plan]) -> Plan:
    """The plans of several views as one: all their grasps, and each view's segments with ids
    moved up by VIEW_ID_STRIDE per view (every view numbers its own segments from 1), so that
    each grasp's object_id still names the segment of the view it came from."""
    if len(plans) == 1:
        return plans[0]
    grasp_sets, segments = [], []
    for k, plan in enumerate(plans):
        array = plan.grasps.array.copy()
        known = array[:, OBJECT_ID] > 0
        array[known, OBJECT_ID] += k * VIEW_ID_STRIDE
        grasp_sets.append(GraspSet(array))
        segments += [replace(s, id=s.id + k * VIEW_ID_STRIDE) for s in plan.segments]
    return Plan(GraspSet.concatenate(grasp_sets), tuple(segments))


@dataclass
class ServerPlanner:
    """graspd through a grasp-server: depth, camera_to_world and the workspace go in, world-frame
    grasps no wider than the Panda's stroke and the segmented objects (for the hand's ranking)
    come back. ``timings_ms`` holds the last answer's."""

    client: GraspClient
    balanced: bool = False
    num_seeds: int = 0
    top_k: int = SERVER_TOP_K
    segments: bool = True  # ask the server for its segments (costs its segmentation's time)

    def __post_init__(self) -> None:
        self.timings_ms: dict[str, float] = {}
        self.model = ""

    def __call__(self, observation: Observation) -> Plan:
        detection = self.client.detect_depth(
            observation.depth, observation.intrinsics, camera_to_world=observation.T_world_cam,
            workspace=observation.workspace, top_k=self.top_k, max_width=PANDA_MAX_OPENING,
            balanced=self.balanced, num_seeds=self.num_seeds, request_id=observation.label,
            return_objects=self.segments)
        if detection.frame_id != "world":
            raise RuntimeError(f"the server answered in frame {detection.frame_id!r}, not 'world'")
        self.timings_ms = detection.timings_ms
        self.model = f"{detection.model_name} {detection.model_version}"
        return Plan(detection.grasps, detection.objects)


def load_planner(spec: str) -> Planner:
    """``module:function`` (e.g. ``my_pkg.planners:plan``) or a PLANNER_ALIASES name -> that callable."""
    module_name, sep, attribute = PLANNER_ALIASES.get(spec, spec).partition(":")
    if not sep or not module_name or not attribute:
        raise ValueError(f"planner {spec!r}: expected module:function")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise ValueError(f"planner {spec!r}: cannot import {module_name!r} ({err})") from None
    planner = getattr(module, attribute, None)
    if not callable(planner):
        raise ValueError(f"planner {spec!r}: {module_name} has no callable {attribute!r}")
    return planner
