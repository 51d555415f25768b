"""Prometheus metrics of one server, on a registry of its own (tests run several servers in
one process; the global registry would mix them)."""

from __future__ import annotations

import logging
import socket
import ssl
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from wsgiref.simple_server import WSGIRequestHandler, make_server

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Gauge,
    GCCollector,
    Histogram,
    Info,
    PlatformCollector,
    ProcessCollector,
    make_wsgi_app,
)
from prometheus_client.exposition import ThreadingWSGIServer

from graspd.server.auth import BearerToken

LOG = logging.getLogger("graspd.server")
# A failed /metrics connection (plaintext to TLS, a reset, a silent client) is one log line;
# at most this many a minute, the rest counted in the next line: clients cannot flood the log.
ERROR_LINES_PER_MINUTE = 10
# Detection takes 0.1-1 s on a CPU; the buckets resolve the 300 ms target and slow outliers.
LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 2.0, 5.0, 10.0)
POINT_BUCKETS = (1e3, 5e3, 1e4, 2e4, 5e4, 1e5, 2e5, 5e5, 1e6)
GRASP_BUCKETS = (0, 1, 5, 10, 20, 50, 100, 200, 500, 1000)


class ServerMetrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        # What the global registry would have had: the process' memory, CPU time and open
        # files (process_*, read from /proc: Linux only), python_info and the GC's work.
        ProcessCollector(registry=r)
        PlatformCollector(registry=r)
        GCCollector(registry=r)
        self.requests = Counter("graspd_requests", "RPCs finished, by method and status code",
                                ["rpc", "code"], registry=r)
        self.latency = Histogram("graspd_request_latency_seconds", "RPC wall time in the server",
                                 ["rpc"], buckets=LATENCY_BUCKETS, registry=r)
        self.stage_latency = Histogram("graspd_stage_latency_seconds", "DetectGrasps time per pipeline stage",
                                       ["stage"], buckets=LATENCY_BUCKETS, registry=r)
        self.in_flight = Gauge("graspd_in_flight_requests", "DetectGrasps requests running or queued",
                               registry=r)
        self.input_points = Histogram("graspd_input_points", "points in a DetectGrasps input after decoding",
                                      buckets=POINT_BUCKETS, registry=r)
        self.grasps_returned = Histogram("graspd_grasps_returned", "grasps in a DetectGrasps response",
                                         buckets=GRASP_BUCKETS, registry=r)
        self.model_info = Info("graspd_model", "loaded models", ["kind"], registry=r)
        self.native_conv = Gauge("graspd_sparse_conv_native",
                                 "1: the sparse conv runs its compiled C++ kernel (a CPU server); "
                                 "0: PyTorch ops (a GPU server, or no compiler or a failed build: the log)",
                                 registry=r)

    def serve(self, port: int, host: str = "0.0.0.0", access: MetricsAccess | None = None) -> int:
        """Prometheus text on http(s)://host:port/metrics from a daemon thread; returns the port.

        prometheus_client's own server has TLS but no bearer-token check, so its WSGI app is
        served here: a token, when set, is required as ``Authorization: Bearer <token>``
        (Prometheus' ``authorization.credentials_file``), else 401.
        """
        access = access or MetricsAccess()
        app = make_wsgi_app(self.registry)
        if access.token:
            app = _bearer_required(app, access.token)
        server_class = _IPv6Server if ":" in host else _Server
        self._http = make_server(host.strip("[]"), port, app, server_class, handler_class=_QuietHandler)
        if access.tls_cert is not None:
            # The handshake in the connection's thread (under its timeout), not in the accept
            # loop, where one silent client would stall every scrape.
            self._http.socket = access.ssl_context().wrap_socket(self._http.socket, server_side=True,
                                                                 do_handshake_on_connect=False)
        threading.Thread(target=self._http.serve_forever, name="graspd-metrics", daemon=True).start()
        return self._http.server_address[1]

    def close(self) -> None:
        if (http := getattr(self, "_http", None)) is not None:
            http.shutdown()
            http.server_close()


@dataclass(frozen=True)
class MetricsAccess:
    """Who may scrape: a bearer token and/or TLS (with client certificates if client_ca)."""

    token: str | None = None
    tls_cert: Path | None = None
    tls_key: Path | None = None
    client_ca: Path | None = None

    def ssl_context(self) -> ssl.SSLContext:
        context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        context.load_cert_chain(str(self.tls_cert), str(self.tls_key))
        if self.client_ca is not None:
            context.load_verify_locations(str(self.client_ca))
            context.verify_mode = ssl.CERT_REQUIRED
        return context


def _bearer_required(app: Callable, token: str) -> Callable:
    bearer = BearerToken(token)

    def guarded(environ: dict, start_response: Callable) -> Iterable[bytes]:
        if bearer.accepts(environ.get("HTTP_AUTHORIZATION", "")):
            return app(environ, start_response)
        start_response("401 Unauthorized", [("Content-Type", "text/plain"),
                                             ("WWW-Authenticate", 'Bearer realm="graspd"')])
        return [f"{BearerToken.REFUSAL}\n".encode()]

    return guarded


class _Server(ThreadingWSGIServer):
    """prometheus_client's threading WSGI server, logging a failed connection in one line
    (socketserver prints each one's traceback to stderr)."""

    _errors = threading.Lock()
    _window_start, _lines, _suppressed = 0.0, 0, 0

    def handle_error(self, request, client_address) -> None:
        err = sys.exc_info()[1]
        with self._errors:
            now = time.monotonic()
            if now - self._window_start >= 60.0:
                self._window_start, self._lines = now, 0
            if self._lines >= ERROR_LINES_PER_MINUTE:
                self._suppressed += 1
                return
            self._lines += 1
            suppressed, self._suppressed = self._suppressed, 0
        more = f" ({suppressed} more not logged)" if suppressed else ""
        LOG.warning("/metrics: connection from %s failed: %s: %s%s", client_address[0],
                    type(err).__name__, " ".join(str(err).split()), more)


class _IPv6Server(_Server):
    address_family = socket.AF_INET6


class _QuietHandler(WSGIRequestHandler):
    timeout = 10.0  # seconds a connection may stay silent (a scrape takes milliseconds)

    def log_message(self, format: str, *args) -> None:  # noqa: A002 - the base class's name
        """Scrapes every few seconds would flood the server's log."""
