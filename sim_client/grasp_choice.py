"""Which of a planner's grasps the Panda executes: the best-scored one that a robot could reach.

Filters, in order: the approach within ``max_approach_angle_deg`` of world -Z (the paper
filters grasps "with an angle exceeding a threshold with the world coordinate system's Z-axis",
after AnyGrasp); the width within the Panda's 0.08 m stroke; then the hand's collision
meshes against the table and the observed cloud along the whole approach (python-fcl).
The hand's pad centre goes on the grasp's contact line (panda_hand.hand_poses); where that
pose collides, the hand may back off along the approach by up to the fingertips' reach past
the pad centre (~7 mm), in ``pad_shift_steps`` steps, the least that clears: the contact
line stays on the pads, at worst at the fingertips, which is where GraspNet's box gripper
has it (its fingers end at the grasp depth). Flat objects on a table need it: with the pad
centre on a line 5 mm up, the fingertips would be 2 mm into the table.
With ``deepen`` set, the hand first tries going deeper along the approach, up to ``deepen``
in ``deepen_steps`` steps, the deepest that clears (GPD's hand search pushes the hand forward
until it meets the cloud): a grasp on the top of a large object at a network's usual depth
of 1 cm puts the pads on its shoulders, which face up out of the friction cone; deeper, they
meet its sides. It is off by default: the planning scene cannot see what the deeper fingers
and palm run into, and with grasps placed well (the oracle's labels) it turns lifts into
collisions (docs/results/journal/2026-12-25-hand-second-pass.md).
The fingers open to the full stroke where the planning scene allows it (VGN's gripper always
does), else to the grasp's width: a network's width is an estimate, and closing from wider
forgives one that is too small, which on 6-10 cm objects is the common error.
The default angle, 60 degrees, is where VGN's simulation stops treating a grasp as top-down
(it lifts grasps beyond it sideways): a wrist over a table reaches that cone comfortably.
The grasps are tried in the order of ``grasp_ranking.rank_scores`` (the score with what
lifting the object asks) where ``ChoiceConfig.ranking`` is set, else in score order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from graspd.client.segments import Segment
from graspd.core.grasp_set import GraspSet
from graspd.sim_client.grasp_ranking import RankingWeights, rank_scores
from graspd.sim_client.hand_collision import HandCollisionChecker, fingertip_reach
from graspd.sim_client.panda_hand import PANDA_MAX_OPENING, hand_poses

MAX_APPROACH_ANGLE_DEG = 60.0


@dataclass(frozen=True)
class ChoiceConfig:
    max_approach_angle_deg: float = MAX_APPROACH_ANGLE_DEG
    max_width: float = PANDA_MAX_OPENING
    pregrasp_distance: float = 0.10  # m: the approach checked, as executed
    pad_shift_steps: int = 6  # backed-off poses tried after the nominal one, 1.2 mm apart (0 = none)
    deepen: float = 0.0  # m: the deepest pose tried before the nominal one (0 = none)
    deepen_steps: int = 6  # deeper poses tried, ``deepen / deepen_steps`` apart
    open_wide: bool = True  # try the full stroke before the grasp's own width
    ranking: RankingWeights | None = RankingWeights()  # None: the planner's score order

    def __post_init__(self) -> None:
        angle = self.max_approach_angle_deg
        if not (isinstance(angle, (int, float)) and 0 < angle <= 180):
            raise ValueError(f"ChoiceConfig.max_approach_angle_deg must lie in (0, 180], "
                             f"got {self.max_approach_angle_deg!r}")
        for name in ("pad_shift_steps", "deepen_steps"):
            steps = getattr(self, name)
            if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
                raise ValueError(f"ChoiceConfig.{name} must be an integer >= 0, got {steps!r}")
        if not (isinstance(self.deepen, (int, float)) and 0 <= self.deepen <= 0.1):
            raise ValueError(f"ChoiceConfig.deepen must be a number of metres in [0, 0.1], "
                             f"got {self.deepen!r}")
        for name in ("max_width", "pregrasp_distance"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0):
                raise ValueError(f"ChoiceConfig.{name} must be a positive number, got {value!r}")


@dataclass(frozen=True)
class Choice:
    """index: the chosen grasp's row in the planner's set (None: none passed); T_world_hand:
    (4, 4) its hand-flange pose; opening: the fingers' opening on the way in (m); pad_shift:
    how far (m) that pose backs off from the pad centre on the contact line (negative: how
    far deeper it goes); rejected: how many grasps each filter dropped before it."""

    index: int | None
    T_world_hand: np.ndarray | None
    opening: float
    pad_shift: float = 0.0
    rejected: dict[str, int] = field(default_factory=dict)


def approach_angles_deg(grasps: GraspSet) -> np.ndarray:
    """(N,) angle between each grasp's approach and world -Z, degrees (world-frame grasps)."""
    down = -grasps.approaches.astype(np.float64)[:, 2]
    return np.degrees(np.arccos(np.clip(down, -1.0, 1.0)))


def choose_grasp(grasps_world: GraspSet, checker: HandCollisionChecker,
                 config: ChoiceConfig = ChoiceConfig(), segments: tuple[Segment, ...] = ()) -> Choice:
    """The first grasp in rank order that passes every filter (grasps and segments in the world
    frame; the segments are the planner's, for the ranking's centre term)."""
    rank = grasps_world.scores if config.ranking is None else rank_scores(grasps_world, segments,
                                                                          config.ranking, config.max_width)
    order = np.argsort(-rank, kind="stable")
    upright = approach_angles_deg(grasps_world) <= config.max_approach_angle_deg
    narrow = grasps_world.widths <= config.max_width
    rejected = {"approach_angle": 0, "width": 0, "collision": 0}
    poses = hand_poses(grasps_world)
    deeper = -np.linspace(config.deepen, 0.0, config.deepen_steps, endpoint=False) if config.deepen else ()
    shifts = np.concatenate([deeper, np.linspace(0.0, fingertip_reach(), config.pad_shift_steps + 1)])
    for i in order:
        if not upright[i]:
            rejected["approach_angle"] += 1
            continue
        if not narrow[i]:
            rejected["width"] += 1
            continue
        width = float(grasps_world.widths[i])
        openings = (config.max_width, width) if config.open_wide and width < config.max_width else (width,)
        for opening in openings:
            for shift in shifts:
                T = poses[i].copy()
                T[:3, 3] -= shift * T[:3, 2]
                if checker.approach_collision(T, opening, config.pregrasp_distance) is None:
                    return Choice(int(i), T, opening, float(shift), rejected)
        rejected["collision"] += 1
    return Choice(None, None, 0.0, 0.0, rejected)
