"""Executing one grasp with the floating Panda hand, and its outcome.

The sequence is the paper's (Sec. IV-E) with VGN's floating gripper: the hand appears at the
pre-grasp pose, ``pregrasp_distance`` back along the approach, fingers open at the grasp's
width; it moves along the approach and stops on contact; the fingers close with a set
force; the hand goes back to the pre-grasp pose, then up, and holds still for
``hold_time``. Success: an object is held between the fingers, clear of the table.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from graspd.sim_client.panda_hand import FINGER_FORCE, PandaHand
from graspd.sim_client.scene import TIME_STEP, Scene

SUCCESS, SLIPPED, NOTHING_GRASPED, COLLISION, NO_FEASIBLE_GRASP = (
    "success", "slipped", "nothing_grasped", "collision", "no_feasible_grasp")
OUTCOMES = (SUCCESS, SLIPPED, NOTHING_GRASPED, COLLISION, NO_FEASIBLE_GRASP)
CLOSED_OPENING = 0.001  # m: fingers nearer than this hold nothing


@dataclass(frozen=True)
class ExecutionConfig:
    """How a grasp is carried out (metres, seconds, newtons).

    contact_tolerance: a contact that stops the approach this close to the grasp pose still
    closes the fingers there; one further out is a collision on approach (VGN aborts on any).
    held_clearance: the held object's lowest point must end at least this far above the table.
    """

    pregrasp_distance: float = 0.10
    approach_speed: float = 0.10
    motion_step: float = 0.002
    contact_tolerance: float = 0.01
    close_time: float = 0.5
    finger_force: float = FINGER_FORCE
    lift_height: float = 0.15
    lift_speed: float = 0.20
    hold_time: float = 1.0
    held_clearance: float = 0.05

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (isinstance(value, (int, float)) and value > 0):
                raise ValueError(f"ExecutionConfig.{name} must be a positive number, got {value!r}")


@dataclass(frozen=True)
class ExecutionResult:
    """outcome: one of OUTCOMES; held: the instance ids lifted (success); touched: the instance
    ids both fingers held when they closed, or (collision) that the hand ran into, 0 = the
    table; opening: the pads' distance then (m);
    approach_left: how far short of the grasp pose the approach stopped (m); steps: physics steps."""

    outcome: str
    held: tuple[int, ...]
    touched: tuple[int, ...]
    opening: float
    approach_left: float
    steps: int


StepHook = Callable[[int], None]  # called after every physics step with the step count so far


class _Runner:
    def __init__(self, scene: Scene, hook: StepHook | None) -> None:
        self.scene, self.hook, self.steps = scene, hook, 0

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.scene.client.stepSimulation()
            self.steps += 1
            if self.hook is not None:
                self.hook(self.steps)

    def wait(self, seconds: float) -> None:
        self.step(max(1, round(seconds / TIME_STEP)))

    def move(self, hand: PandaHand, T_goal: np.ndarray, speed: float, step: float,
             stop_on_contact: bool) -> float:
        """Move the hand's target in a straight line to T_goal; returns the distance left (m)
        when a contact stopped it (0 when it arrived)."""
        start = hand.T_target.copy()
        delta = T_goal[:3, 3] - start[:3, 3]
        length = float(np.linalg.norm(delta))
        n = max(1, int(np.ceil(length / step)))
        sub_steps = max(1, round(length / n / speed / TIME_STEP))
        for i in range(1, n + 1):
            T = T_goal.copy()
            T[:3, 3] = start[:3, 3] + delta * (i / n)
            hand.set_target(T)
            self.step(sub_steps)
            if stop_on_contact and hand.contacts():
                return length * (1.0 - i / n)
        return 0.0


def execute_grasp(scene: Scene, T_world_hand: np.ndarray, opening: float,
                  config: ExecutionConfig = ExecutionConfig(),
                  hook: StepHook | None = None) -> ExecutionResult:
    """Carry out one grasp on ``scene`` with the hand flange's grasp pose (4, 4) and the fingers
    open at ``opening`` (m); the hand is removed again afterwards, the objects stay as they end."""
    T_world_hand = np.asarray(T_world_hand, dtype=np.float64)
    approach = T_world_hand[:3, 2]
    T_pregrasp = T_world_hand.copy()
    T_pregrasp[:3, 3] -= config.pregrasp_distance * approach
    T_lifted = T_pregrasp.copy()
    T_lifted[2, 3] += config.lift_height
    body_to_instance = scene.body_to_instance()
    run = _Runner(scene, hook)
    hand = PandaHand(scene.client, T_pregrasp, opening)
    try:
        run.step()
        left = config.pregrasp_distance
        if not hand.contacts():
            left = run.move(hand, T_world_hand, config.approach_speed, config.motion_step,
                            stop_on_contact=True)
        if left > config.contact_tolerance:
            hit = _instances(hand.contacts(), {**body_to_instance, scene.table_id: 0})
            return ExecutionResult(COLLISION, (), hit, hand.opening, left, run.steps)
        hand.set_fingers(0.0, config.finger_force)
        run.wait(config.close_time)
        touched = _instances(hand.finger_contacts(), body_to_instance)
        closed_at = hand.opening
        run.move(hand, T_pregrasp, config.lift_speed, config.motion_step, stop_on_contact=False)
        run.move(hand, T_lifted, config.lift_speed, config.motion_step, stop_on_contact=False)
        run.wait(config.hold_time)
        held = tuple(i for i in _instances(hand.finger_contacts(), body_to_instance)
                     if scene.client.getAABB(scene.object(i).body_id)[0][2] >= config.held_clearance)
        if held and hand.opening > CLOSED_OPENING:
            outcome = SUCCESS
        elif touched and closed_at > CLOSED_OPENING:
            outcome = SLIPPED
        else:
            outcome = NOTHING_GRASPED
        held = held if outcome == SUCCESS else ()
        return ExecutionResult(outcome, held, touched, closed_at, left, run.steps)
    finally:
        hand.remove()


def _instances(bodies: set[int], body_to_instance: dict[int, int]) -> tuple[int, ...]:
    return tuple(sorted(body_to_instance[b] for b in bodies if b in body_to_instance))
