"""The pybullet benchmark of grasp-sim: clutter-removal rounds (``clutter_removal.run_round``)
on consecutive scene seeds against one planner, and its report.

Rounds use the scene seeds S, S+1, ..., S+N-1, so two runs with the same first seed meet the
same scenes. The planner is any callable (``planners``) or graspd's grasp-server, a running
one or one started here for the run. Writes OUT/report.json (every attempt: scene, grasp,
score, width, outcome, timings; the totals of ``sim_metrics.summarize``), OUT/report.md (the
table) and, with video, a GIF and a PNG strip of each attempt in OUT/videos/.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

from tqdm import tqdm

from graspd.client.local_server import LocalServer
from graspd.client.sdk import GraspClient
from graspd.core.files import write_text_atomic
from graspd.sim_client.clutter_removal import AttemptRecord, BenchmarkConfig, run_round
from graspd.sim_client.objects import ObjectModel
from graspd.sim_client.planners import Planner, ServerPlanner
from graspd.sim_client.scene import Scene
from graspd.sim_client.sim_metrics import markdown_table, summarize
from graspd.sim_client.video import AttemptVideo

REPORT_VERSION = 1
SERVER_TIMEOUT = 120.0  # s: the deadline of each call to the server


@dataclass(frozen=True)
class ServerSource:
    """graspd's grasp-server as the planner: the one at ``target``, or (None) one started here
    with ``server_flags`` (the shipped models unless they name a checkpoint), logging to
    OUT/server.log. balanced: graspable balance sampling; num_seeds: 0 = the server's default."""

    target: str | None = None
    server_flags: tuple[str, ...] = ()
    balanced: bool = False
    num_seeds: int = 0


@dataclass(frozen=True)
class BenchmarkRun:
    """``rounds`` rounds of ``config.scenes`` from scene seed ``first_seed``, written to ``out``;
    label: the planner's name in the report (a server's default: its grasp model's name, with
    "+GBS" when balanced); video: film every attempt; gui: pybullet's window."""

    config: BenchmarkConfig
    rounds: int = 5
    first_seed: int = 0
    out: Path = Path("sim_out")
    label: str | None = None
    video: bool = False
    gui: bool = False

    def __post_init__(self) -> None:
        if self.rounds < 1 or self.first_seed < 0:
            raise ValueError(f"BenchmarkRun: rounds must be >= 1 and first_seed >= 0, got {self.rounds} "
                             f"and {self.first_seed}")

    @property
    def seeds(self) -> range:
        return range(self.first_seed, self.first_seed + self.rounds)


@dataclass(frozen=True)
class BenchmarkResult:
    report: dict  # report.json's fields
    table: str  # report.md's table, one row
    json_path: Path
    markdown_path: Path


@contextmanager
def open_planner(run: BenchmarkRun, planner: Planner | ServerSource) -> Iterator[tuple[Planner, str]]:
    """The planner and its label; a server started here lives as long as the context."""
    if not isinstance(planner, ServerSource):
        if run.label is None:
            raise ValueError("BenchmarkRun.label: name a planner that is not graspd's server")
        yield planner, run.label
        return
    server = None
    target = planner.target
    if target is None:
        run.out.mkdir(parents=True, exist_ok=True)
        server = LocalServer(list(planner.server_flags), log=run.out / "server.log")
    try:
        if server is not None:
            server.wait_serving()
            target = server.target
        with GraspClient(target, timeout=SERVER_TIMEOUT) as client:
            model = next(m for m in client.model_info().models if m.kind == "grasp")
            label = run.label or model.name + ("+GBS" if planner.balanced else "")
            # The segments serve the hand's ranking only: without it the server is spared them.
            yield ServerPlanner(client, balanced=planner.balanced, num_seeds=planner.num_seeds,
                                segments=run.config.choice.ranking is not None), label
    finally:
        if server is not None:
            server.stop()


def attempt_line(record: AttemptRecord) -> str:
    """One attempt as grasp-sim prints it: outcome, target, the grasp (or why none), seconds."""
    g = record.grasp
    grasp = (f"score {g['score']:.3f} width {100 * g['width']:.1f} cm angle {g['approach_angle_deg']:.0f} deg"
             if g else f"{record.candidates} candidates, rejected {record.rejected}")
    target = f" on {record.target}" if record.target else ""
    seconds = " ".join(f"{k} {v:.2f}" for k, v in record.seconds.items())
    return (f"{record.scene} seed {record.seed} attempt {record.attempt}: {record.outcome}{target} "
            f"({grasp}; s: {seconds})")


def run_benchmark(run: BenchmarkRun, models: list[ObjectModel],
                  planner: Planner | ServerSource) -> BenchmarkResult:
    """Every round of ``run`` on ``models``: each attempt printed as it ends (stdout), the progress
    with running SR and completion on stderr; writes report.json and report.md."""
    run.out.mkdir(parents=True, exist_ok=True)
    videos = run.out / "videos"
    if run.video:
        videos.mkdir(exist_ok=True)
    scenes = run.config.scenes
    started = time.perf_counter()
    with open_planner(run, planner) as (plan, label):
        current: dict[str, AttemptVideo] = {}

        def hook_factory(scene: Scene, attempt: int) -> Callable[[int], None] | None:
            if not run.video:
                return None
            current["video"] = AttemptVideo(scene)
            return current["video"]

        def on_attempt(record: AttemptRecord) -> None:
            tqdm.write(attempt_line(record), file=sys.stdout)
            if run.video and record.grasp is not None:
                name = f"{record.scene}-seed{record.seed:04d}-attempt{record.attempt:02d}-{record.outcome}"
                current["video"].save(videos / f"{name}.gif")
                current["video"].save_strip(videos / f"{name}.png")

        rounds = []
        progress = tqdm(run.seeds, desc=f"{label} {scenes}", unit="round", file=sys.stderr)
        for seed in progress:
            record = run_round(scenes, seed, plan, models, run.config, on_attempt, hook_factory, run.gui)
            rounds.append(record.to_dict())
            summary = summarize(rounds)
            progress.set_postfix(sr=f"{summary['sr']['rate'] or 0:.2f}",
                                 completion=f"{summary['completion']['rate'] or 0:.2f}")
    summary = summarize(rounds)
    report = {"version": REPORT_VERSION, "planner": label, "scenes": scenes, "first_seed": run.first_seed,
              "config": asdict(run.config), "wall_seconds": time.perf_counter() - started,
              "summary": summary, "rounds": rounds}
    json_path, markdown_path = run.out / "report.json", run.out / "report.md"
    write_text_atomic(json_path, json.dumps(report, indent=1))
    table = markdown_table([(label, summary)])
    write_text_atomic(markdown_path, f"# {label} on {run.rounds} {scenes} scenes "
                                     f"(seeds {run.seeds[0]}..{run.seeds[-1]})\n\n{table}")
    return BenchmarkResult(report, table, json_path, markdown_path)
