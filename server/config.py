"""grasp-server's settings: command-line flags, each with an environment variable default.

The flag wins over the variable, the variable over the built-in default, so a container sets
GRASPD_* once and an operator can still override one flag by hand (docs/DEPLOY.md).
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path

from graspd.client.argtypes import add_version_flag
from graspd.models.collision_detector import COLLISION_THRESH, GSNET_COLLISION_THRESH
from graspd.models.decode import MAX_GRASPS_PER_SEED
from graspd.models.detector import GRASPS_PER_SEED
from graspd.models.sampling import NUM_SEEDS
from graspd.models.segmentation import PLANE_DBSCAN
from graspd.models.shipped import SHIPPED_GRASP_CHECKPOINT, SHIPPED_SEGMENTATION_CHECKPOINT
from graspd.server.requests import InputLimits

# Inputs sized for a 1280 x 720 float32 depth image (3.7 MB) or 1 M points with colour (15 MB).
MAX_POINTS = 1_000_000
MAX_DEPTH_PIXELS = 1280 * 720
MAX_MESSAGE_BYTES = 16 * 1024 * 1024 + 64 * 1024  # 1 M xyz + rgb, plus the rest of the request
DEFAULT_MAX_GRASPS = 50
MAX_GRASPS = 1000
MAX_SEEDS = 2048  # 2x the default 1024 seeds; the cost: bench/bench_detector.py --num-seeds
# The sparse grid holds |coordinate| < COORD_LIMIT voxels of 5 mm: 81.92 m (models/sparse_conv.py).
MAX_RANGE_M = 80.0
SERVER_LIMITS = InputLimits(MAX_POINTS, MAX_DEPTH_PIXELS, MAX_GRASPS, DEFAULT_MAX_GRASPS, MAX_SEEDS,
                            MAX_RANGE_M, MAX_GRASPS_PER_SEED, GRASPS_PER_SEED, NUM_SEEDS)


def _setting(default, env: str, kind: type, help: str = ""):  # noqa: A002 - argparse's name
    """A ServerConfig field with its flag's environment variable, type and help: one definition."""
    return field(default=default, metadata={"env": env, "kind": kind, "help": help})


@dataclass(frozen=True)
class ServerConfig:
    """grasp-server's settings; each field is the flag --FIELD-NAME and the variable its
    metadata names (docs/DEPLOY.md lists them). tls_cert/tls_key: PEM files (both or
    neither), served on the gRPC port and /metrics; shutdown_delay, then grace_seconds: the
    SIGTERM drain (server/main.py)."""

    host: str = _setting("0.0.0.0", "GRASPD_HOST", str, "address the gRPC and metrics servers bind")
    port: int = _setting(50051, "GRASPD_PORT", int, "gRPC port (grasp service, health, reflection)")
    metrics_port: int = _setting(9100, "GRASPD_METRICS_PORT", int, "Prometheus /metrics port (0 = off)")
    checkpoint: Path = _setting(SHIPPED_GRASP_CHECKPOINT, "GRASPD_CHECKPOINT", Path,
                                "grasp network checkpoint (default: the shipped erf-cpu model)")
    segmentation: str = _setting(str(SHIPPED_SEGMENTATION_CHECKPOINT), "GRASPD_SEGMENTATION", str,
                                 f"segmenter checkpoint for balanced sampling, or {PLANE_DBSCAN!r} "
                                 "(default: the shipped segmenter)")
    device: str = _setting("cpu", "GRASPD_DEVICE", str, "cpu or cuda")
    max_concurrency: int = _setting(1, "GRASPD_MAX_CONCURRENCY", int, "detections that run at the same time")
    max_queue: int = _setting(8, "GRASPD_MAX_QUEUE", int,
                              "requests that may wait for a free slot; more get RESOURCE_EXHAUSTED")
    torch_threads: int = _setting(0, "GRASPD_TORCH_THREADS", int,
                                  "torch intra-op threads (0 = torch's default)")
    tls_cert: Path | None = _setting(None, "GRASPD_TLS_CERT", Path, "PEM server certificate chain")
    tls_key: Path | None = _setting(None, "GRASPD_TLS_KEY", Path, "PEM private key of --tls-cert")
    tls_client_ca: Path | None = _setting(None, "GRASPD_TLS_CLIENT_CA", Path,
                                          "PEM roots client certificates must chain to (mutual TLS, "
                                          "gRPC and /metrics)")
    token_file: Path | None = _setting(None, "GRASPD_TOKEN_FILE", Path,
                                       "file holding the bearer token clients (and /metrics scrapers) "
                                       "must send")
    shutdown_delay: float = _setting(2.0, "GRASPD_SHUTDOWN_DELAY", float,
                                     "on SIGTERM, seconds of NOT_SERVING health before the port closes")
    grace_seconds: float = _setting(10.0, "GRASPD_GRACE_SECONDS", float,
                                    "on SIGTERM, then how long in-flight requests may finish")
    collision_thresh: float = _setting(COLLISION_THRESH, "GRASPD_COLLISION_THRESH", float,
                                       "occupied fraction of the gripper that counts as a collision "
                                       f"(GSNet's: {GSNET_COLLISION_THRESH:g})")
    warmup: bool = True  # --no-warmup: report SERVING without a warm-up detection (tests)

    def __post_init__(self) -> None:
        for name in ("port", "max_concurrency"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')}: must be >= 1, got {getattr(self, name)}")
        for name in ("metrics_port", "max_queue", "torch_threads"):
            if getattr(self, name) < 0:
                raise ValueError(f"--{name.replace('_', '-')}: must be >= 0, got {getattr(self, name)}")
        for name in ("shutdown_delay", "grace_seconds", "collision_thresh"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"--{name.replace('_', '-')}: must be >= 0, got {getattr(self, name)}")
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("--tls-cert and --tls-key: give both or neither")
        if self.tls_client_ca is not None and self.tls_cert is None:
            raise ValueError("--tls-client-ca: needs --tls-cert and --tls-key (mutual TLS is TLS first)")
        if self.device not in ("cpu", "cuda"):
            raise ValueError(f"--device: must be cpu or cuda, got {self.device!r}")

    @property
    def segmentation_checkpoint(self) -> Path | None:
        return None if self.segmentation == PLANE_DBSCAN else Path(self.segmentation)


def parse_config(argv: Sequence[str] | None = None, environ: Mapping[str, str] | None = None) -> ServerConfig:
    """Flags > GRASPD_* environment variables > ServerConfig defaults. Raises SystemExit (argparse)
    on a malformed flag and ValueError (naming the flag) on an inconsistent setting."""
    environ = os.environ if environ is None else environ
    parser = argparse.ArgumentParser(prog="grasp-server", description="graspd gRPC grasp detection server")
    add_version_flag(parser)
    for setting in fields(ServerConfig):
        if "env" not in setting.metadata:
            continue
        env, kind = setting.metadata["env"], setting.metadata["kind"]
        default = setting.default
        if env in environ:
            try:
                default = kind(environ[env])
            except ValueError as err:
                raise ValueError(f"{env}: {err}") from err
        parser.add_argument("--" + setting.name.replace("_", "-"), type=kind, default=default,
                            help=f"{setting.metadata['help']} [env {env}, default {setting.default}]")
    parser.add_argument("--no-warmup", dest="warmup", action="store_false",
                        help="report SERVING without a warm-up detection")
    return ServerConfig(**vars(parser.parse_args(argv)))
