"""grasp-server's settings: command-line flags, each with an environment variable default.

The flag wins over the variable, the variable over the built-in default, so a container sets
GRASPD_* once and an operator can still override one flag by hand (docs/DEPLOY.md).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path

from graspd.client.argtypes import OneLineErrorParser, add_version_flag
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
# Bounds on what a client may hold without sending work: a call that sends headers and no
# message costs a coroutine and its HTTP/2 stream (~22 KB), no thread (server/servicer.py).
MAX_CALLS = 1000  # calls held at once, idle ones included; more get RESOURCE_EXHAUSTED
MAX_STREAMS_PER_CONNECTION = 100  # calls one connection may hold open; more wait in the client
REQUEST_READ_TIMEOUT_S = 30.0  # a request's message must arrive by then: 16 MiB at 5 Mbit/s
HANDSHAKE_TIMEOUT_S = 5.0  # a TCP connection without its HTTP/2 (and TLS) handshake is closed then
KEEPALIVE_S, KEEPALIVE_TIMEOUT_S = 60.0, 20.0  # ping a quiet client; no answer: drop the connection
MAX_CONNECTION_IDLE_S = 300.0  # a connection holding no call this long gets GOAWAY
# Any connection gets GOAWAY after MAX_CONNECTION_AGE_S, and its calls still open
# MAX_CONNECTION_AGE_GRACE_S later are cancelled: no call (one without a deadline, a stuck
# one) outlives both; clients reconnect at once and the SDK retries what was cut.
MAX_CONNECTION_AGE_S, MAX_CONNECTION_AGE_GRACE_S = 1800.0, 300.0
GRPC_SERVER_OPTIONS = (
    ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
    ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
    ("grpc.so_reuseport", 0),  # a second server on a taken port must fail, not share it
    ("grpc.max_concurrent_streams", MAX_STREAMS_PER_CONNECTION),
    ("grpc.server_handshake_timeout_ms", int(1e3 * HANDSHAKE_TIMEOUT_S)),
    ("grpc.keepalive_time_ms", int(1e3 * KEEPALIVE_S)),
    ("grpc.keepalive_timeout_ms", int(1e3 * KEEPALIVE_TIMEOUT_S)),
    ("grpc.max_connection_idle_ms", int(1e3 * MAX_CONNECTION_IDLE_S)),
    ("grpc.max_connection_age_ms", int(1e3 * MAX_CONNECTION_AGE_S)),
    ("grpc.max_connection_age_grace_ms", int(1e3 * MAX_CONNECTION_AGE_GRACE_S)),
)
MAX_PORT = 65535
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
    max_calls: int = _setting(MAX_CALLS, "GRASPD_MAX_CALLS", int,
                              "gRPC calls held at once on every method, idle ones included; more get "
                              "RESOURCE_EXHAUSTED")
    request_read_timeout: float = _setting(REQUEST_READ_TIMEOUT_S, "GRASPD_REQUEST_READ_TIMEOUT", float,
                                           "seconds a call may take to send its request message (health's "
                                           "included); later: DEADLINE_EXCEEDED")
    warmup: bool = True  # --no-warmup: report SERVING without a warm-up detection (tests)

    def __post_init__(self) -> None:
        for name in ("port", "metrics_port"):
            if (value := getattr(self, name)) > MAX_PORT:
                raise ValueError(f"--{name.replace('_', '-')}: must be <= {MAX_PORT}, got {value}")
        for name in ("port", "max_concurrency", "max_calls"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')}: must be >= 1, got {getattr(self, name)}")
        for name in ("metrics_port", "max_queue", "torch_threads"):
            if getattr(self, name) < 0:
                raise ValueError(f"--{name.replace('_', '-')}: must be >= 0, got {getattr(self, name)}")
        for name in ("shutdown_delay", "grace_seconds", "collision_thresh"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"--{name.replace('_', '-')}: must be >= 0, got {getattr(self, name)}")
        if not 0 < self.request_read_timeout < math.inf:
            raise ValueError(f"--request-read-timeout: must be > 0 and finite, "
                             f"got {self.request_read_timeout}")
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("--tls-cert and --tls-key: give both or neither")
        if self.tls_client_ca is not None and self.tls_cert is None:
            raise ValueError("--tls-client-ca: needs --tls-cert and --tls-key (mutual TLS is TLS first)")
        if self.device not in ("cpu", "cuda"):
            raise ValueError(f"--device: must be cpu or cuda, got {self.device!r}")

    @property
    def segmentation_checkpoint(self) -> Path | None:
        return None if self.segmentation == PLANE_DBSCAN else Path(self.segmentation)

    @property
    def bind_host(self) -> str:
        """--host as the socket APIs take it: an IPv6 address without its brackets."""
        return self.host.strip("[]")

    def grpc_address(self, port: int) -> str:
        """host:port as grpc parses it: an IPv6 address in brackets ("::1" or "[::1]" alike)."""
        host = self.bind_host
        return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def parse_config(argv: Sequence[str] | None = None, environ: Mapping[str, str] | None = None) -> ServerConfig:
    """Flags > GRASPD_* environment variables > ServerConfig defaults. Raises SystemExit (argparse)
    on a malformed flag and ValueError (naming the flag) on an inconsistent setting."""
    environ = os.environ if environ is None else environ
    parser = OneLineErrorParser(prog="grasp-server", description="graspd gRPC grasp detection server")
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
