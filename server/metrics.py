"""Prometheus metrics of one server, on a registry of its own (tests run several servers in
one process; the global registry would mix them)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, Info, start_http_server

# Detection takes 0.1-1 s on a CPU; the buckets resolve the 300 ms target and slow outliers.
LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 2.0, 5.0, 10.0)
POINT_BUCKETS = (1e3, 5e3, 1e4, 2e4, 5e4, 1e5, 2e5, 5e5, 1e6)
GRASP_BUCKETS = (0, 1, 5, 10, 20, 50, 100, 200, 500, 1000)


class ServerMetrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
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

    def serve(self, port: int, host: str = "0.0.0.0") -> None:
        """Prometheus text on http://host:port/metrics, from a daemon thread."""
        start_http_server(port, addr=host, registry=self.registry)
