"""Clutter removal in pybullet: a planner's grasps executed by a Panda hand until the table is clear.

Scenes (paper Sec. IV-E, Table V; VGN's pile and packed):
- "small": 6 objects drawn from the paper's small-scale YCB objects, dropped in a pile;
- "mixed": 6 drawn from all of the paper's YCB objects (small and medium-to-large);
- "pile" / "packed": 6 pybullet_data random_urdfs held out of graspd's training ("similar"),
  dropped in a pile or standing packed: they need nothing downloaded;
- "household": 6 of the household objects (sim_client.household: mugs, staplers, bottles,
  ..., none of a YCB test object's category), dropped in a pile: the hand's choices are
  made on these and on pile / packed, and only reported on the YCB kinds;
- "large": 6 of 24 generated large objects (``objects.large_model``: bottles, boxes and
  cans of 8-25 cm, 0.1-1.5 kg), dropped in a pile: the non-YCB counterpart of the mixed
  scenes' medium-to-large objects, which neither the training pool nor the other kinds hold.
A round: observe, plan, choose (reach, width, fcl collision), execute; a held object is
removed and the scene settles; with ``views`` 2 a second camera opposite the first observes
too, the planner plans on each view and the hand chooses among both views' grasps in the
planning scene of both; the round ends when the table is clear, after
``max_failures_in_row`` failures in a row (VGN's rule: 2) or after ``max_attempts``.
Every random choice derives from the round's seed, so each planner meets the same scenes.
"""

from __future__ import annotations

import collections
import functools
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from graspd.core.camera import depth_to_points
from graspd.core.files import cache_dir
from graspd.core.grasp_set import GraspSet
from graspd.core.transforms import transform_points
from graspd.sim_client.grasp_choice import ChoiceConfig, approach_angles_deg, choose_grasp
from graspd.sim_client.grasp_execution import (
    NO_FEASIBLE_GRASP,
    SUCCESS,
    ExecutionConfig,
    StepHook,
    execute_grasp,
)
from graspd.sim_client.hand_collision import HandCheckConfig, HandCollisionChecker
from graspd.sim_client.household import HOUSEHOLD_OBJECTS
from graspd.sim_client.objects import (
    LARGE_SCENE_POOL,
    ObjectModel,
    household_model,
    large_model,
    random_urdf_ids,
    random_urdf_model,
    ycb_models,
)
from graspd.sim_client.observation import fixed_cameras, observe
from graspd.sim_client.planners import Planner, TruthPlanner, as_plan, merge_plans
from graspd.sim_client.rendering import DepthNoise, RenderedFrame
from graspd.sim_client.scene import Scene, SceneConfig, build_scene

SCENE_KINDS = ("small", "mixed", "pile", "packed", "household", "large")
YCB_KINDS = ("small", "mixed")
# The paper's Table V (072-f and 072-i have no google_16k scan, so they are not in YCB's release).
YCB_SMALL = ("011_banana", "012_strawberry", "031_spoon", "037_scissors", "038_padlock",
             "072-d_toy_airplane", "073-c_lego_duplo")
YCB_MEDIUM_LARGE = ("004_sugar_box", "006_mustard_bottle", "010_potted_meat_can", "013_apple", "016_pear",
                    "019_pitcher_base", "021_bleach_cleanser", "035_power_drill")
OBJECTS_PER_SCENE = 6  # paper Sec. IV-E
MAX_FAILURES_IN_ROW = 2  # VGN's clutter-removal rule
SMALL_OBJECT_EXTENT = 0.04  # m: a non-YCB object whose middle extent is under this takes small grasps
TARGET_RADIUS = 0.02  # m: the grasped object is the one with a pixel this close to the contact line
_CAMERA_STREAM, _NOISE_STREAM = 0, 1  # sub-seeds of a round's seed
OBJECT_CACHE_ENV = "GRASPD_SIM_OBJECTS"  # where the household and large objects' URDFs are written


@dataclass(frozen=True)
class BenchmarkConfig:
    scenes: str = "pile"
    objects: int = OBJECTS_PER_SCENE
    max_attempts: int = 3 * OBJECTS_PER_SCENE
    max_failures_in_row: int = MAX_FAILURES_IN_ROW
    # Lateral friction of every object once the scene has settled (None: each URDF's own): the
    # household objects' 1 rarely lets a grasp slip, at YCB's 0.5 the same layouts can.
    object_friction: float | None = None
    views: int = 1  # cameras fixed in the cell: 1, or 2 (the second opposite the first)
    noise: DepthNoise = DepthNoise()
    choice: ChoiceConfig = ChoiceConfig()
    execution: ExecutionConfig = ExecutionConfig()
    check: HandCheckConfig = HandCheckConfig()

    def __post_init__(self) -> None:
        if self.scenes not in SCENE_KINDS:
            raise ValueError(f"BenchmarkConfig.scenes must be one of {SCENE_KINDS}, got {self.scenes!r}")
        for name in ("objects", "max_attempts", "max_failures_in_row"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"BenchmarkConfig.{name} must be an integer >= 1, got {value!r}")
        if self.views not in (1, 2) or isinstance(self.views, bool):
            raise ValueError(f"BenchmarkConfig.views must be 1 or 2, got {self.views!r}")
        friction = self.object_friction
        if friction is not None and not (isinstance(friction, (int, float)) and 0 < friction <= 10):
            raise ValueError(f"BenchmarkConfig.object_friction must be a number in (0, 10] or None, "
                             f"got {friction!r}")
        if self.choice.pregrasp_distance != self.execution.pregrasp_distance:
            raise ValueError("BenchmarkConfig: the choice must check the approach that is executed (pregrasp "
                             f"{self.choice.pregrasp_distance} != {self.execution.pregrasp_distance})")


@dataclass
class AttemptRecord:
    """One attempt. grasp: the executed grasp (world frame) or None; target: the object whose
    surface the contact line met (None: none within TARGET_RADIUS); touched: what the fingers
    closed on, or (collision) what the hand ran into ("table" included); times in seconds."""

    scene: str
    seed: int
    attempt: int
    outcome: str
    grasp: dict | None
    target: str | None
    target_class: str | None
    held: list[str]
    touched: list[str]
    candidates: int
    rejected: dict[str, int]
    seconds: dict[str, float]
    detector_ms: dict[str, float] = field(default_factory=dict)


@dataclass
class RoundRecord:
    scene: str
    seed: int
    placed: list[str]
    removed: list[str]
    ended_by: str  # "cleared", "failures" or "attempt_cap"
    attempts: list[AttemptRecord]

    def to_dict(self) -> dict:
        return asdict(self)


def scene_models(kind: str, ycb_dir: Path | None) -> list[ObjectModel]:
    """The object pool a scene kind draws from (YCB kinds need ``ycb_dir``)."""
    if kind not in SCENE_KINDS:
        raise ValueError(f"unknown scene kind {kind!r}: expected one of {SCENE_KINDS}")
    if kind == "household":
        folder = cache_dir(OBJECT_CACHE_ENV, "sim-objects")
        return [household_model(name, cache_dir=folder) for name in HOUSEHOLD_OBJECTS]
    if kind == "large":
        folder = cache_dir(OBJECT_CACHE_ENV, "sim-objects")
        return [large_model(i, cache_dir=folder) for i in range(LARGE_SCENE_POOL)]
    if kind not in YCB_KINDS:
        return [random_urdf_model(i) for i in random_urdf_ids("similar")]
    if ycb_dir is None:
        raise ValueError(f"scenes {kind!r} are YCB objects: give the YCB folder")
    wanted = YCB_SMALL if kind == "small" else YCB_SMALL + YCB_MEDIUM_LARGE
    models = [m for m in ycb_models(ycb_dir) if m.name in wanted]
    missing = sorted(set(wanted) - {m.name for m in models})
    if missing:
        raise FileNotFoundError(f"the YCB folder {ycb_dir} lacks {', '.join(missing)}")
    return models


def object_class(model: ObjectModel) -> str:
    """"small" or "medium_large": the paper's Table V for YCB, the mesh's size otherwise."""
    if model.source == "ycb":
        return "small" if model.name in YCB_SMALL else "medium_large"
    return "small" if _middle_extent(model.mesh, model.scale) < SMALL_OBJECT_EXTENT else "medium_large"


@functools.lru_cache(maxsize=1024)
def _middle_extent(mesh: Path, scale: float) -> float:
    return float(np.sort(trimesh.load(mesh, force="mesh").extents)[1] * scale)


def build_round_scene(kind: str, seed: int, models: list[ObjectModel], objects: int,
                      gui: bool = False) -> Scene:
    mode = "packed" if kind == "packed" else "pile"
    config = SceneConfig(min_objects=objects, max_objects=objects, mode=mode)
    return build_scene(models, config, seed=seed, gui=gui)


def set_object_friction(scene: Scene, friction: float) -> None:
    """Every object's lateral friction (pybullet combines it with the pads' 1.0 by product)."""
    for placed in scene.objects:
        scene.client.changeDynamics(placed.body_id, -1, lateralFriction=friction)


def run_round(kind: str, seed: int, planner: Planner, models: list[ObjectModel],
              config: BenchmarkConfig = BenchmarkConfig(),
              on_attempt: Callable[[AttemptRecord], None] | None = None,
              hook_factory: Callable[[Scene, int], StepHook | None] | None = None,
              gui: bool = False) -> RoundRecord:
    """One round of clutter removal on the scene of ``seed``; ``on_attempt`` sees each attempt
    as it ends, ``hook_factory(scene, attempt)`` may give a physics-step hook (video)."""
    with build_round_scene(kind, seed, models, config.objects, gui) as scene:
        if config.object_friction is not None:
            set_object_friction(scene, config.object_friction)
        names = {o.instance_id: o.model.name for o in scene.objects}
        classes = {o.instance_id: object_class(o.model) for o in scene.objects}
        cameras = fixed_cameras(np.random.default_rng([seed, _CAMERA_STREAM]), config.views)
        attempts: list[AttemptRecord] = []
        removed: list[str] = []
        failures = 0
        ended_by = "cleared"
        while scene.objects:
            if failures >= config.max_failures_in_row:
                ended_by = "failures"
                break
            if len(attempts) >= config.max_attempts:
                ended_by = "attempt_cap"
                break
            n = len(attempts)
            hook = hook_factory(scene, n) if hook_factory is not None else None
            record = _attempt(scene, kind, seed, n, planner, cameras, names, classes, config, hook)
            attempts.append(record)
            removed += record.held
            failures = 0 if record.outcome == SUCCESS else failures + 1
            if on_attempt is not None:
                on_attempt(record)
        return RoundRecord(kind, seed, sorted(names.values()), removed, ended_by, attempts)


def _attempt(scene: Scene, kind: str, seed: int, n: int, planner: Planner,
             cameras: list[np.ndarray], names: dict[int, str], classes: dict[int, str],
             config: BenchmarkConfig, hook: StepHook | None) -> AttemptRecord:
    seconds: dict[str, float] = {}
    clock = time.perf_counter()
    # The first view's noise stream is the one-camera benchmark's, so its observations are those.
    views = [observe(scene, T, np.random.default_rng([seed, _NOISE_STREAM, n, *([k] if k else [])]),
                     f"{kind}-{seed}-{n}" + (f"-view{k}" if k else ""), config.noise)
             for k, T in enumerate(cameras)]
    observations = [observation for observation, _ in views]
    seconds["render"], clock = _lap(clock)
    truth = isinstance(planner, TruthPlanner)
    plans, detector_ms = [], collections.Counter()
    for observation in observations:
        plans.append(as_plan(planner.plan_from_truth(observation, scene) if truth else planner(observation)))
        detector_ms.update(getattr(planner, "timings_ms", {}))  # summed over the views
    plan = merge_plans(plans)
    grasps = plan.grasps
    seconds["detect"], clock = _lap(clock)
    checker = HandCollisionChecker.from_observations(observations, config.check)
    choice = choose_grasp(grasps, checker, config.choice, plan.segments)
    seconds["check"], clock = _lap(clock)
    common = dict(scene=kind, seed=seed, attempt=n, candidates=len(grasps), rejected=choice.rejected,
                  detector_ms=dict(detector_ms))
    if choice.index is None:
        return AttemptRecord(outcome=NO_FEASIBLE_GRASP, grasp=None, target=None, target_class=None, held=[],
                             touched=[], seconds=seconds, **common)
    grasp = grasps[choice.index]
    target = _target_instance([frame for _, frame in views], grasp)
    result = execute_grasp(scene, choice.T_world_hand, choice.opening, config.execution, hook)
    held = [names[i] for i in result.held]
    touched = [names.get(i, "table") for i in result.touched]
    for instance_id in result.held:
        scene.remove_object(instance_id)
    scene.settle()
    scene.remove_fallen()
    seconds["physics"], clock = _lap(clock)
    return AttemptRecord(outcome=result.outcome, grasp=_grasp_dict(grasp, choice.opening, choice.pad_shift),
                         target=names.get(target), target_class=classes.get(target), held=held,
                         touched=touched, seconds=seconds, **common)


def _lap(clock: float) -> tuple[float, float]:
    now = time.perf_counter()
    return now - clock, now


def _target_instance(frames: list[RenderedFrame], grasp: GraspSet) -> int | None:
    """The instance with the clean frames' nearest object pixel to the grasp's contact point."""
    points, instances = [], []
    for frame in frames:
        frame_points, pixels = depth_to_points(frame.depth, frame.intrinsics)
        instance = frame.instance.reshape(-1)[pixels]
        points.append(transform_points(frame.T_world_cam, frame_points[instance > 0].astype(np.float64)))
        instances.append(instance[instance > 0])
    points, instance = np.concatenate(points), np.concatenate(instances)
    if not len(points):
        return None
    contact = grasp.translations[0] + grasp.depths[0] * grasp.approaches[0]
    distance = np.linalg.norm(points - contact, axis=1)
    nearest = int(np.argmin(distance))
    return int(instance[nearest]) if distance[nearest] <= TARGET_RADIUS else None


def _grasp_dict(grasp: GraspSet, opening: float, pad_shift: float) -> dict:
    """The executed grasp: its own fields, plus how the hand carried it out (opening, pad_shift)."""
    return {"score": float(grasp.scores[0]), "width": float(grasp.widths[0]), "depth": float(grasp.depths[0]),
            "opening": opening, "pad_shift": pad_shift,
            "position": grasp.translations[0].astype(float).tolist(),
            "quaternion_xyzw": grasp.quaternions_xyzw[0].astype(float).tolist(),
            "approach_angle_deg": float(approach_angles_deg(grasp)[0])}
