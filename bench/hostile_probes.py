"""Clients that hold a grasp-server's calls and connections without doing work, for
faults_server.py and fuzz_server.py: calls that send headers and never a message, TCP
connections that never speak, /metrics connections reset midway, and a health prober."""

from __future__ import annotations

import socket
import statistics
import struct
import threading
import time
from dataclasses import dataclass, field

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

OWN_CONNECTION = ("grpc.use_local_subchannel_pool", 1)  # a channel that shares no connection
STREAMS_PER_CONNECTION = 100  # the server's cap (server/config.py): more on one connection would wait


class IdleCalls:
    """``count`` calls to ``method`` that send headers, never a message, and have no deadline,
    spread over enough connections that the server holds every one; ``release()`` ends them."""

    def __init__(self, target: str, method: str, count: int) -> None:
        self._never = threading.Event()
        self.channels = [grpc.insecure_channel(target, options=[OWN_CONNECTION])
                         for _ in range(-(-count // STREAMS_PER_CONNECTION))]

        def no_message():
            self._never.wait()
            yield from ()

        methods = [channel.stream_unary(method, lambda b: b, lambda b: b) for channel in self.channels]
        self.calls = [methods[i // STREAMS_PER_CONNECTION].future(no_message()) for i in range(count)]

    def release(self) -> None:
        self._never.set()
        for channel in self.channels:
            channel.close()


@dataclass
class HealthProbe:
    """Health checks every ``period_s`` on a connection of their own, in a thread, until stop()."""

    target: str
    period_s: float = 0.05
    timeout_s: float = 2.0
    latencies_ms: list[float] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run)
        self._thread.start()

    def _run(self) -> None:
        channel = grpc.insecure_channel(self.target, options=[OWN_CONNECTION])
        stub = health_pb2_grpc.HealthStub(channel)
        while not self._stop.is_set():
            start = time.perf_counter()
            try:
                status = stub.Check(health_pb2.HealthCheckRequest(), timeout=self.timeout_s).status
                if status != health_pb2.HealthCheckResponse.SERVING:
                    self.failures.append(health_pb2.HealthCheckResponse.ServingStatus.Name(status))
            except grpc.RpcError as err:
                self.failures.append(err.code().name)
            self.latencies_ms.append(1e3 * (time.perf_counter() - start))
            self._stop.wait(self.period_s)
        channel.close()

    def stop(self) -> dict[str, float]:
        self._stop.set()
        self._thread.join()
        ms = sorted(self.latencies_ms)
        return {"checks": len(ms), "failed": len(self.failures), "p50_ms": round(statistics.median(ms), 1),
                "p99_ms": round(ms[min(len(ms) - 1, int(0.99 * len(ms)))], 1), "max_ms": round(ms[-1], 1)}


def silent_connections(port: int, count: int, give_up_s: float = 60.0) -> list[float]:
    """Open ``count`` TCP connections that never send a byte; seconds until the server closed
    each (``give_up_s`` for one still open then)."""
    start = time.monotonic()
    sockets = [socket.create_connection(("127.0.0.1", port), timeout=5) for _ in range(count)]
    closed = []
    for s in sockets:
        s.settimeout(max(give_up_s - (time.monotonic() - start), 0.01))
        try:
            while s.recv(4096):  # the server's SETTINGS frame, then the close
                pass
            closed.append(time.monotonic() - start)
        except ConnectionResetError:
            closed.append(time.monotonic() - start)
        except TimeoutError:
            closed.append(give_up_s)
        s.close()
    return closed


def reset_midway(port: int) -> None:
    """A connection that sends half an HTTP request line and resets (RST, not FIN)."""
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    s.sendall(b"GET /metr")
    s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    s.close()
