"""The models behind the service and the admission control in front of them.

``DetectionEngine`` owns the grasp detector and the segmenter, runs at most
``max_concurrency`` detections at once, lets ``max_queue`` more wait, and turns away the
rest (``errors.OverloadedError`` -> RESOURCE_EXHAUSTED): a CPU server that queued without bound would
answer every request late instead of some requests now.

The models load and every detection runs on the engine's own ``max_concurrency`` threads,
never on the thread that built the engine or received the request: torch's OpenMP keeps a
pool of worker threads per calling thread, and once a process holds more OpenMP threads
than it has cores, libgomp's workers stop spin-waiting and sleep between parallel regions
(~1,200-1,650 context switches per detection, the backbone ~25 % slower;
docs/results/journal/2026-12-17-speed-third-pass.md).
With one detection slot the process has one pool, the size of torch's thread count.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from graspd.client.segments import Segment, summarize_segments
from graspd.core.grasp_set import GraspSet
from graspd.models.checkpoint_io import file_version
from graspd.models.collision_detector import CollisionConfig
from graspd.models.detector import DetectOptions, GraspDetector
from graspd.models.segmentation import (
    PLANE_DBSCAN,
    PlaneDBSCANSegmenter,
    PointSegmenter,
    Segmenter,
    load_segmenter,
)
from graspd.server.errors import CancelledError, DeadlineExceededError, OverloadedError
from graspd.server.requests import DetectInput


@dataclass(frozen=True)
class ModelDescription:
    kind: str  # "grasp" or "segmentation"
    name: str
    version: str  # the first 12 hex digits of the checkpoint's SHA-256, or "builtin"
    config: dict


@dataclass(frozen=True)
class EngineResult:
    grasps: GraspSet
    frame_id: str
    timings_ms: dict[str, float]
    objects: tuple[Segment, ...] = ()


class DetectionEngine:
    def __init__(self, detector: GraspDetector, segmenter: Segmenter, models: tuple[ModelDescription, ...],
                 max_concurrency: int = 1, max_queue: int = 8,
                 workers: ThreadPoolExecutor | None = None) -> None:
        """workers: the detection threads (``load`` passes the ones that loaded the models);
        None = new ones, max_concurrency of them."""
        self.detector = detector
        self.segmenter = segmenter
        self.models = models
        self._slots = threading.Semaphore(max_concurrency)
        self._admitted = threading.BoundedSemaphore(max_concurrency + max_queue)
        self._workers = workers or _detection_threads(max_concurrency)

    @classmethod
    def load(cls, checkpoint: Path, segmentation: Path | None, device: str = "cpu",
             max_concurrency: int = 1, max_queue: int = 8,
             collision: CollisionConfig | None = None) -> DetectionEngine:
        """Raises FileNotFoundError / CheckpointError (one line each) for a bad checkpoint."""
        workers = _detection_threads(max_concurrency)
        try:
            detector, segmenter = workers.submit(_load_models, checkpoint, segmentation, device,
                                                 collision).result()
        except BaseException:
            workers.shutdown()
            raise
        grasp = ModelDescription("grasp", detector.config.name, file_version(checkpoint),
                                 detector.config.to_dict())
        if isinstance(segmenter, PointSegmenter):
            seg = ModelDescription("segmentation", "point-segmenter", file_version(segmentation),
                                   segmenter.config.to_dict())
        else:
            assert isinstance(segmenter, PlaneDBSCANSegmenter)
            seg = ModelDescription("segmentation", PLANE_DBSCAN, "builtin", asdict(segmenter.config))
        return cls(detector, segmenter, (grasp, seg), max_concurrency, max_queue, workers)

    def detect(self, request: DetectInput, time_remaining: Callable[[], float | None],
               is_active: Callable[[], bool]) -> EngineResult:
        """Admit and run one request (``admit``, then ``run``)."""
        with self.admit():
            return self.run(request, time_remaining, is_active)

    def admit(self) -> Admission:
        """A slot or queue place for one request, held until the returned Admission exits.
        Raises errors.OverloadedError at once when all are taken."""
        if not self._admitted.acquire(blocking=False):
            raise OverloadedError("all detection slots and queue places are busy")
        return Admission(self._admitted)

    def has_room(self) -> bool:
        """Whether ``admit`` would succeed now: the servicer asks before it reads a request."""
        try:
            with self.admit():
                return True
        except OverloadedError:
            return False

    def run(self, request: DetectInput, time_remaining: Callable[[], float | None],
            is_active: Callable[[], bool]) -> EngineResult:
        """Run one admitted request. ``time_remaining`` (seconds, None = no deadline) bounds
        the wait for a slot; ``is_active`` is polled between stages. Raises CancelledError or
        DeadlineExceededError."""
        start = time.perf_counter()
        remaining = time_remaining()
        # A deadline beyond what a lock can wait (grpc's "none" can read as centuries) is none.
        wait = None if remaining is None or remaining >= threading.TIMEOUT_MAX else max(remaining, 0.0)
        if not self._slots.acquire(timeout=wait):
            raise DeadlineExceededError("the deadline passed while the request was queued")
        try:
            return self._workers.submit(self._run, request, time_remaining, is_active,
                                        queued_ms=1e3 * (time.perf_counter() - start)).result()
        finally:
            self._slots.release()

    def _run(self, request: DetectInput, time_remaining: Callable[[], float | None],
             is_active: Callable[[], bool], queued_ms: float) -> EngineResult:
        def check() -> None:
            if not is_active():
                remaining = time_remaining()
                expired = remaining is not None and remaining <= 0
                if expired:
                    raise DeadlineExceededError("the deadline passed")
                raise CancelledError("the client cancelled")

        check()
        timings = {"queue": queued_ms}
        instance = request.instance
        if instance is None and (request.balanced or request.keep_ids or request.return_objects):
            t0 = time.perf_counter()
            instance = self.segmenter.segment(request.points)
            timings["segmentation"] = 1e3 * (time.perf_counter() - t0)
            check()
        options = DetectOptions(max_grasps=request.max_grasps, min_score=request.min_score,
                                max_width=request.max_width, collision_check=request.collision_check,
                                balanced=request.balanced, num_seeds=request.num_seeds,
                                grasps_per_seed=request.grasps_per_seed, keep_object_ids=request.keep_ids)
        detection = self.detector.detect(request.points, options, instance=instance, between_stages=check)
        grasps = detection.grasps
        frame_id = "camera"
        if request.camera_to_world is not None:
            grasps, frame_id = grasps.transformed(request.camera_to_world), "world"
        objects = (summarize_segments(request.points, instance, request.camera_to_world)
                   if request.return_objects else ())
        timings.update(detection.timings_ms)
        return EngineResult(grasps, frame_id, timings, objects)

    def warm_up(self) -> None:
        """One detection (with segmentation and GBS) on a synthetic box on a table, so the
        first client request does not pay for lazy initialisation."""
        rng = np.random.default_rng(0)
        table = np.c_[rng.uniform(-0.2, 0.2, (4000, 2)), np.full(4000, 0.6)]
        box = rng.uniform((-0.03, -0.03, 0.55), (0.03, 0.03, 0.6), (2000, 3))
        points = np.concatenate([table, box]).astype(np.float32)
        request = DetectInput(points=points, instance=None, max_grasps=10, min_score=0.0, max_width=None,
                              collision_check=True, balanced=True, keep_ids=(), camera_to_world=None,
                              request_id="warm-up", input_points=len(points))
        self._workers.submit(self._run, request, lambda: None, lambda: True, queued_ms=0.0).result()

    def close(self) -> None:
        """Stop the detection threads once the running detections end."""
        self._workers.shutdown(wait=True)


class Admission:
    """One taken slot or queue place; leaving the ``with`` block gives it back."""

    def __init__(self, places: threading.BoundedSemaphore) -> None:
        self._places = places

    def __enter__(self) -> Admission:
        return self

    def __exit__(self, *exc: object) -> None:
        self._places.release()


def _detection_threads(count: int) -> ThreadPoolExecutor:
    return ThreadPoolExecutor(count, thread_name_prefix="graspd-detect")


def _load_models(checkpoint: Path, segmentation: Path | None, device: str,
                 collision: CollisionConfig | None) -> tuple[GraspDetector, Segmenter]:
    detector = GraspDetector.from_checkpoint(checkpoint, device=device, collision=collision)
    return detector, load_segmenter(segmentation, device=device)
