"""grasp-server: load the models, serve graspd.v1 with health and reflection, drain on SIGTERM.

Start-up order: load the checkpoints (a missing or corrupt one ends the process with a
one-line reason and exit code 2), bind the port with the health service NOT_SERVING, warm
up, then SERVING. SIGTERM / SIGINT: health goes NOT_SERVING and new detections get
UNAVAILABLE (the SDK retries them) for --shutdown-delay seconds while the port stays open,
so probes and load balancers see the drain; then the port closes and the requests still
running or queued get --grace-seconds to finish; exit code 0.

gRPC is grpc.aio's, on an event loop in a thread of its own (``graspd-grpc``): health,
reflection and admission are coroutines there, so no number of stalled calls can take the
threads they need (server/servicer.py); ``start`` and ``stop`` stay plain calls.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import socket
import ssl
import sys
import threading
import time
from collections.abc import Coroutine, Sequence
from typing import Any, TypeVar

import grpc
import torch
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from graspd.models import native_conv
from graspd.models.checkpoint_io import CheckpointError
from graspd.models.collision_detector import CollisionConfig
from graspd.models.process_settings import configure_process
from graspd.server.bounded_reads import BoundedReadInterceptor
from graspd.server.config import (
    GRPC_SERVER_OPTIONS,
    SERVER_LIMITS,
    ServerConfig,
    parse_config,
)
from graspd.server.engine import DetectionEngine
from graspd.server.metrics import MetricsAccess, ServerMetrics
from graspd.server.servicer import SERVICE_NAME, GraspDetectorServicer, TokenAuthInterceptor

LOG = logging.getLogger("graspd.server")
T = TypeVar("T")


class GraspServer:
    """One running server; ``stop()`` is what SIGTERM does."""

    def __init__(self, config: ServerConfig) -> None:
        self.config = config
        if config.torch_threads:
            torch.set_num_threads(config.torch_threads)
        token = None
        if config.token_file is not None:
            token = _read_text(config.token_file, "--token-file").strip()
            if not token:
                raise ValueError(f"--token-file: {config.token_file} is empty")
        self.metrics = ServerMetrics()
        self.engine = DetectionEngine.load(config.checkpoint, config.segmentation_checkpoint, config.device,
                                           config.max_concurrency, config.max_queue,
                                           CollisionConfig(collision_thresh=config.collision_thresh))
        for m in self.engine.models:
            self.metrics.model_info.labels(m.kind).info({"name": m.name, "version": m.version})
        self.native_conv = torch.device(config.device).type == "cpu" and native_conv.available()
        self.metrics.native_conv.set(int(self.native_conv))
        self.servicer = GraspDetectorServicer(self.engine, SERVER_LIMITS, self.metrics,
                                              config.max_concurrency + config.max_queue,
                                              config.request_read_timeout)
        _check_port_free(config.bind_host, config.port)
        self._loop = asyncio.new_event_loop()
        threading.Thread(target=self._loop.run_forever, name="graspd-grpc", daemon=True).start()
        self.port = self._on_loop(self._bind(token))
        if config.metrics_port:
            access = MetricsAccess(token, config.tls_cert, config.tls_key, config.tls_client_ca)
            try:
                self.metrics.serve(config.metrics_port, config.host, access)
            except ssl.SSLError as err:
                raise ValueError(f"--tls-cert / --tls-key / --tls-client-ca: unusable for /metrics: "
                                 f"{err.reason or err}") from err
            except OSError as err:
                raise ValueError(f"--metrics-port: cannot listen on {config.metrics_port}: "
                                 f"{err.strerror}") from err

    async def _bind(self, token: str | None) -> int:
        """The grpc.aio server with every service, bound (not started), health NOT_SERVING;
        returns the port."""
        config = self.config
        self.health = health.aio.HealthServicer()
        await self._set_health(health_pb2.HealthCheckResponse.NOT_SERVING)
        interceptors: list[grpc.aio.ServerInterceptor] = [BoundedReadInterceptor(config.request_read_timeout)]
        if token:
            interceptors.append(TokenAuthInterceptor(token, self.metrics))
        self.server = grpc.aio.server(interceptors=interceptors, options=GRPC_SERVER_OPTIONS,
                                      maximum_concurrent_rpcs=config.max_calls)
        self.server.add_generic_rpc_handlers((self.servicer.handler(),))
        health_pb2_grpc.add_HealthServicer_to_server(self.health, self.server)
        reflection.enable_server_reflection(
            (SERVICE_NAME, health_pb2.DESCRIPTOR.services_by_name["Health"].full_name,
             reflection.SERVICE_NAME), self.server)
        address = config.grpc_address(config.port)
        try:
            if config.tls_cert is not None:
                client_ca = (None if config.tls_client_ca is None
                             else _read_bytes(config.tls_client_ca, "--tls-client-ca"))
                credentials = grpc.ssl_server_credentials(
                    [(_read_bytes(config.tls_key, "--tls-key"), _read_bytes(config.tls_cert, "--tls-cert"))],
                    root_certificates=client_ca, require_client_auth=client_ca is not None)
                bound = self.server.add_secure_port(address, credentials)
            else:
                bound = self.server.add_insecure_port(address)
        except RuntimeError:  # grpcio raises on a failed bind (older versions return 0)
            bound = 0
        if bound == 0:
            raise ValueError(f"--port: cannot listen on {address} (in use, or not an address here)")
        return bound

    def start(self) -> None:
        self._on_loop(self.server.start())
        LOG.info("listening on %s:%d (metrics on %d); warming up", self.config.host, self.port,
                 self.config.metrics_port)
        if self.config.warmup:
            self.engine.warm_up()
        self.servicer.ready.set()
        self._on_loop(self._set_health(health_pb2.HealthCheckResponse.SERVING))
        models = ", ".join(f"{m.kind} {m.name}@{m.version}" for m in self.engine.models)
        conv = "the native kernel" if self.native_conv else "PyTorch ops"
        LOG.info("SERVING %s; sparse conv on %s", models, conv)

    def stop(self) -> None:
        LOG.info("draining: NOT_SERVING for %.1f s, then in-flight requests get %.1f s",
                 self.config.shutdown_delay, self.config.grace_seconds)
        self.servicer.draining.set()  # first: a probe that sees NOT_SERVING must find detections refused
        self._on_loop(self.health.enter_graceful_shutdown())
        time.sleep(self.config.shutdown_delay)
        self._on_loop(self.server.stop(self.config.grace_seconds))
        self.servicer.close()
        self.engine.close()
        self.metrics.close()
        self._loop.call_soon_threadsafe(self._loop.stop)
        LOG.info("stopped")

    async def _set_health(self, status: int) -> None:
        for service in ("", SERVICE_NAME):
            await self.health.set(service, status)

    def _on_loop(self, coroutine: Coroutine[Any, Any, T]) -> T:
        """Run ``coroutine`` on the gRPC event loop and wait for its result."""
        return asyncio.run_coroutine_threadsafe(coroutine, self._loop).result()


def _check_port_free(host: str, port: int) -> None:
    """Bind the port once in Python first: grpc's own failure also prints a C-core log line,
    and a failed start must say why in one line."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    try:
        socket.create_server((host, port), family=family).close()
    except OSError as err:
        raise ValueError(f"--port: cannot listen on {host}:{port}: {err.strerror}") from err


def _read_bytes(path, flag: str) -> bytes:
    try:
        return path.read_bytes()
    except OSError as err:
        raise ValueError(f"{flag}: cannot read {path}: {err.strerror}") from err


def _read_text(path, flag: str) -> str:
    return _read_bytes(path, flag).decode("utf-8", errors="replace")


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s grasp-server %(levelname)s %(message)s")
    configure_process()
    try:
        config = parse_config(argv)
        server = GraspServer(config)
    except (ValueError, FileNotFoundError, CheckpointError) as err:
        print(f"grasp-server: {err}", file=sys.stderr)
        return 2
    stopping = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stopping.set())
    server.start()
    while not stopping.wait(1.0):  # a timed wait keeps the main thread responsive to signals
        pass
    server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
