"""grasp-sim: clutter removal in pybullet with a floating Panda hand against a grasp planner.

    grasp-sim --scenes small --rounds 20 --seed 0 --ycb ../shared/ycb --out sim_out/erf-small
    grasp-sim --scenes pile --rounds 5 --checkpoint models/checkpoints/gsnet-cpu.pt
    grasp-sim --scenes packed --server localhost:50051 --balanced
    grasp-sim --scenes pile --planner my_pkg.planners:plan
    grasp-sim --scenes mixed --planner oracle --ycb ../shared/ycb

Rounds use the scene seeds S, S+1, ..., S+N-1, so two runs with the same --seed meet the
same scenes. Without --server or --planner a grasp-server is started here on the shipped
models (or --checkpoint). Writes OUT/report.json (every attempt: scene, grasp, score,
width, outcome, timings), OUT/report.md (the table) and, with --video, a GIF and a PNG
strip of each attempt in OUT/videos/ (sim_client.benchmark). Exit codes: 0 ok, 2 bad
arguments, 1 the run failed (server, planner).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from graspd.client.argtypes import add_version_flag, at_least, reports_os_errors
from graspd.client.sdk import GraspdError
from graspd.core.files import ensure_writable
from graspd.sim_client.benchmark import BenchmarkRun, ServerSource, run_benchmark
from graspd.sim_client.clutter_removal import SCENE_KINDS, YCB_KINDS, BenchmarkConfig, scene_models
from graspd.sim_client.grasp_choice import MAX_APPROACH_ANGLE_DEG, ChoiceConfig
from graspd.sim_client.grasp_execution import ExecutionConfig
from graspd.sim_client.grasp_ranking import RankingWeights
from graspd.sim_client.hand_collision import HandCheckConfig
from graspd.sim_client.occupancy import ShadowConfig
from graspd.sim_client.panda_hand import FINGER_FORCE
from graspd.sim_client.planners import load_planner
from graspd.sim_client.rendering import DepthNoise

PROG = "grasp-sim"
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_version_flag(parser)
    parser.add_argument("--scenes", choices=SCENE_KINDS, default="pile",
                        help="small / mixed: YCB objects (paper Table V, needs --ycb); pile / packed: "
                             "pybullet_data objects (default pile); household: the household objects "
                             "(pip install 'graspd[household]'); large: generated bottles, boxes and cans "
                             "of 8-25 cm")
    parser.add_argument("--rounds", type=at_least(int, 1), default=5, help="scenes to clear (default 5)")
    parser.add_argument("--seed", type=at_least(int, 0), default=0, help="first scene seed (default 0)")
    parser.add_argument("--ycb", type=Path, default=None, help="YCB folder (<name>/model.urdf)")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--server", default=None, metavar="HOST:PORT", help="a running grasp-server")
    source.add_argument("--checkpoint", type=Path, default=None,
                        help="start a grasp-server here on this grasp network (default: the shipped erf-cpu)")
    source.add_argument("--planner", default=None, metavar="MODULE:FUNCTION",
                        help="any planner: a callable (Observation) -> world-frame GraspSet; 'oracle' = "
                             "graspd's force-closure labels of the objects at their true poses, which "
                             "only a simulator knows (the benchmark's ceiling, not a robot's planner)")
    parser.add_argument("--balanced", action="store_true", help="graspable balance sampling on the server")
    parser.add_argument("--seeds", type=at_least(int, 0), default=0,
                        help="seed points per detection (0 = the server's default)")
    parser.add_argument("--max-angle", type=float, default=MAX_APPROACH_ANGLE_DEG,
                        help=f"largest angle of the approach from world -Z, degrees (default "
                             f"{MAX_APPROACH_ANGLE_DEG:g})")
    parser.add_argument("--finger-force", type=at_least(float, 1.0), default=FINGER_FORCE,
                        help=f"grasping force per finger, N (default {FINGER_FORCE:g}, the Franka Hand's)")
    parser.add_argument("--pad-shift-steps", type=at_least(int, 0), default=ChoiceConfig.pad_shift_steps,
                        help="backed-off hand poses tried where the pad-centre pose collides "
                             f"(default {ChoiceConfig.pad_shift_steps}; 0 = the pad centre only)")
    parser.add_argument("--deepen", type=at_least(float, 0.0), default=ChoiceConfig.deepen,
                        help="how much deeper along the approach than the grasp the hand tries first, m, "
                             "in 6 steps, the deepest the planning scene clears (default 0: the grasp's own "
                             "depth)")
    parser.add_argument("--no-open-wide", action="store_true",
                        help="open the fingers to the grasp's width only "
                             "(default: the full stroke where the collision check allows it)")
    ranking = parser.add_mutually_exclusive_group()
    ranking.add_argument("--rank-weights", type=_weights, default=RankingWeights(), metavar="C,G,W",
                         help="the hand's ranking: weights of the centre, gravity and width terms "
                              "against the score (sim_client/grasp_ranking.py; default "
                              f"{RankingWeights.centre:g},{RankingWeights.gravity:g},{RankingWeights.width:g})")
    ranking.add_argument("--no-ranking", action="store_true",
                         help="try the grasps in the planner's score order")
    parser.add_argument("--shadow-depth", type=at_least(float, 0.0), default=ShadowConfig.shadow_depth,
                        help="how far (m) behind the observed surfaces the planning scene counts the unseen "
                             f"space as occupied (default {ShadowConfig.shadow_depth:g}; 0 = the observed "
                             "cloud only)")
    parser.add_argument("--object-friction", type=at_least(float, 0.01), default=None, metavar="MU",
                        help="every object's lateral friction once the scene has settled (default: each "
                             "object's own; YCB's is 0.5, the other objects' 1)")
    parser.add_argument("--views", type=int, choices=(1, 2), default=BenchmarkConfig.views,
                        help="cameras in the cell (default 1; 2: a second opposite the first, whose depth "
                             "image the planner also plans on and the planning scene also holds)")
    parser.add_argument("--max-attempts", type=at_least(int, 1), default=BenchmarkConfig.max_attempts,
                        help=f"attempts per round at most (default {BenchmarkConfig.max_attempts})")
    parser.add_argument("--no-noise", action="store_true", help="perfect depth (default: D435-like noise)")
    parser.add_argument("--server-flag", action="append", default=[], metavar="FLAG",
                        help="extra grasp-server flag when starting one (repeat)")
    parser.add_argument("--label", default=None, help="the planner's name in the report")
    parser.add_argument("--out", type=Path, default=Path("sim_out"))
    parser.add_argument("--gui", action="store_true", help="watch in pybullet's window (needs a display)")
    parser.add_argument("--video", action="store_true",
                        help="a GIF and a PNG strip of every attempt in OUT/videos/")
    args = parser.parse_args(argv)
    if args.scenes in YCB_KINDS and args.ycb is None:
        parser.error(f"--scenes {args.scenes} needs --ycb DIR (the YCB objects)")
    if args.planner is not None and (args.balanced or args.seeds or args.server_flag):
        parser.error("--balanced, --seeds and --server-flag are options of graspd's server, not of --planner")
    return args


def _weights(text: str) -> RankingWeights:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{text!r}: expected CENTRE,GRAVITY,WIDTH, three numbers in [0, 1]")
    try:
        return RankingWeights(*(float(p) for p in parts))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{text!r}: {err}") from None


@reports_os_errors(PROG)
def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        ensure_writable(args.out, "--out", directory=True)
        choice = ChoiceConfig(max_approach_angle_deg=args.max_angle, pad_shift_steps=args.pad_shift_steps,
                              deepen=args.deepen, open_wide=not args.no_open_wide,
                              ranking=None if args.no_ranking else args.rank_weights)
        shadow = ShadowConfig(shadow_depth=args.shadow_depth) if args.shadow_depth > 0 else None
        config = BenchmarkConfig(scenes=args.scenes, max_attempts=args.max_attempts,
                                 object_friction=args.object_friction, views=args.views,
                                 noise=DepthNoise(enabled=not args.no_noise), choice=choice,
                                 execution=ExecutionConfig(finger_force=args.finger_force),
                                 check=HandCheckConfig(shadow=shadow))
        models = scene_models(args.scenes, args.ycb)
        checkpoint = ["--checkpoint", str(args.checkpoint)] if args.checkpoint else []
        planner = (load_planner(args.planner) if args.planner is not None else
                   ServerSource(target=args.server, server_flags=(*checkpoint, *args.server_flag),
                                balanced=args.balanced, num_seeds=args.seeds))
        run = BenchmarkRun(config, rounds=args.rounds, first_seed=args.seed, out=args.out,
                           label=args.label or args.planner, video=args.video, gui=args.gui)
    except (ValueError, FileNotFoundError) as err:
        print(f"{PROG}: {err}", file=sys.stderr)
        return EXIT_USAGE
    try:
        result = run_benchmark(run, models, planner)
    except (GraspdError, RuntimeError, TimeoutError, OSError) as err:
        print(f"{PROG}: {' '.join(str(err).split())}", file=sys.stderr)
        return EXIT_FAILED
    print(result.table, end="")
    print(f"wrote {result.json_path} and {result.markdown_path}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
