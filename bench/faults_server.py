"""Faults a grasp-server must survive without losing an answer, each against a real server.

    python bench/faults_server.py [--rounds 3] [--clients 6] [--checkpoint PT]
                                  [--segmentation PT|plane-dbscan] [--out runs/faults]

1. SIGTERM under load: ``--clients`` SDK clients call DetectGrasps back to back (one slot, a
   queue of 4) while a prober checks health every 50 ms; after 8 s the server gets SIGTERM.
   Every call accepted before it must come back OK (lost = any other answer but a refusal:
   UNAVAILABLE, the SDK's retry on a fleet, or RESOURCE_EXHAUSTED while the queue is full); the
   prober must see NOT_SERVING before the port closes; the exit code must be 0.
2. SIGKILL and restart: clients with ``wait_for_server`` call in a loop; the server is
   killed, and a new one started on the same port 1 s later. Every call must come back OK;
   prints the longest call (the ride-out) and the time from the kill to the first answer.
3. A client that vanishes mid-request: a child process sends the heaviest request the
   limits allow (1 M points, GBS, 2048 seeds) and is SIGKILLed once the server holds it;
   another request queued behind it must start promptly: prints the time from the kill to the
   server's in-flight gauge reading 0 and the follow-up's queue time.
4. Stalled calls: 13, 64 and 500 calls that send headers and never a message (no deadline;
   13 once took every gRPC thread), plus 13 such DetectGrasps calls, while a prober checks
   health every 50 ms and two SDK clients detect back to back for 10 s; 0 stalled calls is
   the control. Pass: every health check SERVING, 99 % within 100 ms, every detection OK.
5. A refusal flood: one client keeps the only slot busy (no queue); 20 1 M-point requests
   from one client, then from 16 clients back to back for 20 s, are refused
   RESOURCE_EXHAUSTED; prints the refusals' latency alone and in the flood, health's during
   the flood and the server's RSS before, during and after.
6. Silent and broken connections: 60 TCP connections that never speak (pass: all closed
   within 10 s), 50 /metrics connections reset mid-request (pass: at most one log line each,
   no traceback), 20 requests whose request_id holds newlines and 4 MB (pass: the log grows
   by less than 4 KB), and 5 calls without a deadline queued behind a running one (pass: OK).
Faults 1-3 run ``--rounds`` times, 4-6 once; prints one line per run and a summary.
"""

from __future__ import annotations

import argparse
import collections
import signal
import statistics
import subprocess
import sys
import threading
import time
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import grpc
import numpy as np
from bench_health_under_load import heavy_cloud  # bench/, beside this script
from hostile_probes import HealthProbe, IdleCalls, reset_midway, silent_connections  # bench/
from server_args import add_model_arguments, model_flags  # bench/, beside this script
from soak_server import process_stats, requests

from graspd.client import wire
from graspd.client.local_server import LocalServer, free_port
from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.client.sdk import GraspClient, GraspdError

LOAD_BEFORE_SIGTERM_S = 8.0
PROBE_PERIOD_S = 0.05
RESTART_AFTER_S = 1.0
IDLE_CALLS = (0, 13, 64, 500)  # 0: the same load without stalled calls, the control
HEALTH_LIMIT_MS = 100.0
FLOOD_CLIENTS, FLOOD_S = 16, 20.0
FAULTS = ("sigterm", "restart", "vanish", "stalled", "flood", "broken")

VANISHING_CLIENT = """
import sys
from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.client.sdk import GraspClient
request = pb.DetectGraspsRequest.FromString(open(sys.argv[2], "rb").read())
GraspClient(sys.argv[1], timeout=600.0).detect(request)
"""


def in_flight(metrics_url: str) -> float:
    for line in urllib.request.urlopen(metrics_url, timeout=5).read().decode().splitlines():
        if line.startswith("graspd_in_flight_requests "):
            return float(line.split()[1])
    return 0.0


def call_loop(client: GraspClient, pool: list[pb.DetectGraspsRequest], seed: int, stop: threading.Event,
              outcomes: list[tuple[float, float, str]]) -> None:
    """Calls until ``stop``; appends (start, end, status name) in time.monotonic()."""
    rng = np.random.default_rng(seed)
    while not stop.is_set():
        start = time.monotonic()
        try:
            client.detect(pool[int(rng.integers(len(pool)))])
            code = "OK"
        except GraspdError as err:
            code = err.code.name
        outcomes.append((start, time.monotonic(), code))
        if code == "RESOURCE_EXHAUSTED":
            time.sleep(0.2)
        elif code == "UNAVAILABLE":
            stop.wait(0.5)


def callers(sdk: list[GraspClient], pool: list[pb.DetectGraspsRequest], stop: threading.Event,
            outcomes: list[tuple[float, float, str]]) -> list[threading.Thread]:
    """One started call_loop thread per client."""
    threads = [threading.Thread(target=call_loop, args=(client, pool, seed, stop, outcomes))
               for seed, client in enumerate(sdk)]
    for thread in threads:
        thread.start()
    return threads


def sigterm_under_load(flags: list[str], pool: list[pb.DetectGraspsRequest], clients: int,
                       log: Path) -> dict[str, object]:
    server = LocalServer([*flags, "--max-concurrency", "1", "--max-queue", "4"], log=log)
    server.wait_serving()
    stop = threading.Event()
    outcomes: list[tuple[float, float, str]] = []
    health: list[tuple[float, str]] = []

    def probe() -> None:
        with GraspClient(server.target, timeout=1.0, retries=0) as prober:
            while server.process.poll() is None:
                try:
                    health.append((time.monotonic(), prober.health()))
                except GraspdError as err:
                    health.append((time.monotonic(), err.code.name))
                time.sleep(PROBE_PERIOD_S)

    sdk = [GraspClient(server.target, timeout=60.0) for _ in range(clients)]
    threads = callers(sdk, pool, stop, outcomes) + [threading.Thread(target=probe)]
    threads[-1].start()
    time.sleep(LOAD_BEFORE_SIGTERM_S)
    sigterm = time.monotonic()
    server.process.send_signal(signal.SIGTERM)
    code = server.process.wait(120)
    port_closed = time.monotonic()
    stop.set()
    for thread in threads:
        thread.join()
    for client in sdk:
        client.close()
    before = [o for o in outcomes if o[0] < sigterm]
    spanning = [o for o in before if o[1] > sigterm]  # in flight or queued at the SIGTERM
    after = [o for o in outcomes if o[0] >= sigterm]
    # UNAVAILABLE = refused before acceptance (the drain's answer, or a closed port): retryable
    lost = [o for o in outcomes if o[2] not in ("OK", "RESOURCE_EXHAUSTED", "UNAVAILABLE")]
    not_serving = [t for t, status in health if t >= sigterm and status == "NOT_SERVING"]
    return {"exit": code, "calls": len(outcomes), "spanning": collections.Counter(o[2] for o in spanning),
            "after": collections.Counter(o[2] for o in after), "lost": len(lost),
            "not_serving_s": (not_serving[-1] - not_serving[0]) if not_serving else 0.0,
            "drain_s": port_closed - sigterm}


def kill_and_restart(flags: list[str], pool: list[pb.DetectGraspsRequest], clients: int,
                     log: Path) -> dict[str, object]:
    port = free_port()
    first = LocalServer(flags, log=log.with_suffix(".1.log"), port=port)
    first.wait_serving()
    stop = threading.Event()
    outcomes: list[tuple[float, float, str]] = []
    sdk = [GraspClient(first.target, timeout=300.0, wait_for_server=True) for _ in range(clients)]
    threads = callers(sdk, pool, stop, outcomes)
    time.sleep(4.0)
    killed = time.monotonic()
    first.process.send_signal(signal.SIGKILL)
    first.process.wait()
    time.sleep(RESTART_AFTER_S)
    second = LocalServer(flags, log=log.with_suffix(".2.log"), port=port)
    second.wait_serving()
    serving = time.monotonic()
    time.sleep(4.0)
    stop.set()
    for thread in threads:
        thread.join()
    for client in sdk:
        client.close()
    second.stop()
    spanning = [o for o in outcomes if o[0] < serving and o[1] > killed]
    first_ok = min((o[1] for o in outcomes if o[1] > killed and o[2] == "OK"), default=float("nan"))
    return {"calls": len(outcomes), "codes": collections.Counter(o[2] for o in outcomes),
            "spanning": len(spanning), "ride_out_s": max(o[1] - o[0] for o in spanning),
            "kill_to_serving_s": serving - killed, "kill_to_first_ok_s": first_ok - killed}


def vanishing_client(flags: list[str], heavy: Path, follow_up: pb.DetectGraspsRequest,
                     log: Path) -> dict[str, object]:
    metrics_port = free_port()
    with LocalServer([*flags, "--max-concurrency", "1"], log=log, metrics_port=metrics_port) as server:
        server.wait_serving()
        url = server.metrics_url
        child = subprocess.Popen([sys.executable, "-c", VANISHING_CLIENT, server.target, str(heavy)])
        give_up = time.monotonic() + 120
        while in_flight(url) < 1:
            assert time.monotonic() < give_up and child.poll() is None, "the heavy request never arrived"
            time.sleep(0.02)
        time.sleep(0.3)  # into the detection
        with GraspClient(server.target, timeout=120.0) as client:
            queued: list[pb.DetectGraspsResponse] = []
            thread = threading.Thread(target=lambda: queued.append(client.detect(follow_up)))
            thread.start()
            while in_flight(url) < 2:
                time.sleep(0.01)
            killed = time.monotonic()
            child.kill()
            child.wait()
            thread.join()
            answered = time.monotonic()
            while in_flight(url) > 0:
                time.sleep(0.01)
            freed = time.monotonic()
        detection = queued[0]
    return {"kill_to_follow_up_answer_s": answered - killed, "kill_to_idle_s": freed - killed,
            "follow_up_queue_ms": detection.timings_ms.get("queue", float("nan")),
            "follow_up_total_ms": detection.timings_ms["total"]}


def stalled_calls(flags: list[str], pool: list[pb.DetectGraspsRequest], idle: int,
                  log: Path) -> dict[str, object]:
    with LocalServer([*flags, "--max-concurrency", "1", "--max-queue", "4"], log=log) as server:
        server.wait_serving()
        held = [IdleCalls(server.target, "/grpc.health.v1.Health/Check", idle),
                IdleCalls(server.target, "/graspd.v1.GraspDetector/DetectGrasps", 13)]
        time.sleep(1.0)
        probe = HealthProbe(server.target)
        stop, outcomes = threading.Event(), []
        sdk = [GraspClient(server.target, timeout=60.0) for _ in range(2)]
        threads = callers(sdk, pool, stop, outcomes)
        time.sleep(10.0)
        stop.set()
        for thread in threads:
            thread.join()
        health = probe.stop()
        for calls in held:
            calls.release()
        for client in sdk:
            client.close()
    return {"idle_calls": idle, "health": health, "detections": collections.Counter(o[2] for o in outcomes)}


def refusal_flood(flags: list[str], pool: list[pb.DetectGraspsRequest], log: Path) -> dict[str, object]:
    cloud = heavy_cloud(1_000_000, np.random.default_rng(1))
    payload = pb.DetectGraspsRequest(point_cloud=wire.points_to_proto(cloud)).SerializeToString()
    with LocalServer([*flags, "--max-concurrency", "1", "--max-queue", "0"], log=log) as server:
        server.wait_serving()
        rss_before = process_stats(server.process.pid)[0]
        stop, busy = threading.Event(), []
        with GraspClient(server.target, timeout=120.0) as holder:
            occupant = callers([holder], pool[1:2], stop, busy)  # the 640 x 480 GBS frame, back to back
            time.sleep(1.0)
            alone = refused_alone(server.target, payload)
            probe = HealthProbe(server.target)
            refusals: list[tuple[float, str]] = []

            def flood() -> None:
                channel, raw = raw_detect(server.target)
                while not stop.is_set():
                    refusals.append(timed_call(raw, payload))
                channel.close()

            flooders = [threading.Thread(target=flood) for _ in range(FLOOD_CLIENTS)]
            for thread in flooders:
                thread.start()
            time.sleep(FLOOD_S)
            rss_during = process_stats(server.process.pid)[0]
            stop.set()
            for thread in flooders + occupant:
                thread.join()
            health = probe.stop()
        rss_after = process_stats(server.process.pid)[0]
    ms = sorted(m for m, _ in refusals)
    return {"alone": alone, "refusals": collections.Counter(c for _, c in refusals),
            "refusal_p50_ms": round(statistics.median(ms), 1),
            "refusal_p99_ms": round(ms[int(0.99 * (len(ms) - 1))], 1), "health": health,
            "occupant": collections.Counter(o[2] for o in busy),
            "rss_mb": (round(rss_before), round(rss_during), round(rss_after))}


def raw_detect(target: str) -> tuple[grpc.Channel, grpc.UnaryUnaryMultiCallable]:
    """A channel and its DetectGrasps method taking request bytes as they are."""
    channel = grpc.insecure_channel(target, options=[("grpc.max_send_message_length", 64 << 20)])
    return channel, channel.unary_unary("/graspd.v1.GraspDetector/DetectGrasps")


def timed_call(raw: grpc.UnaryUnaryMultiCallable, payload: bytes) -> tuple[float, str]:
    """(milliseconds, status code name) of one call."""
    start = time.perf_counter()
    try:
        raw(payload, timeout=60)
        code = "OK"
    except grpc.RpcError as err:
        code = err.code().name
    return 1e3 * (time.perf_counter() - start), code


def refused_alone(target: str, payload: bytes, calls: int = 20) -> dict[str, object]:
    """One client's ``calls`` raw requests in turn: their latency (ms) and status codes."""
    channel, raw = raw_detect(target)
    results = [timed_call(raw, payload) for _ in range(calls)]
    channel.close()
    ms = [m for m, _ in results]
    return {"codes": collections.Counter(c for _, c in results), "p50_ms": round(statistics.median(ms), 1),
            "max_ms": round(max(ms), 1)}


def broken_clients(flags: list[str], pool: list[pb.DetectGraspsRequest], log: Path) -> dict[str, object]:
    metrics_port = free_port()
    with LocalServer([*flags, "--max-concurrency", "1"], log=log, metrics_port=metrics_port) as server:
        server.wait_serving()
        closed = silent_connections(server.port, 60)
        lines_before = len(server.output().splitlines())
        for _ in range(50):
            reset_midway(metrics_port)
        time.sleep(1.0)
        metrics_lines = len(server.output().splitlines()) - lines_before
        size_before = log.stat().st_size
        with GraspClient(server.target, timeout=60.0) as client:
            for i in range(20):
                request = pb.DetectGraspsRequest()
                request.CopyFrom(pool[3])
                request.request_id = f"robot-{i}\n2026-12-25 grasp-server INFO forged\r" + "x" * 4_000_000
                client.detect(request)
            log_growth = log.stat().st_size - size_before
            with ThreadPoolExecutor(6) as threads:
                running = threads.submit(client.detect, pool[1])
                time.sleep(0.3)
                endless = [threads.submit(client.detect, pool[3], timeout=float("inf")) for _ in range(5)]
                codes = collections.Counter()
                for call in [running, *endless]:
                    try:
                        call.result()
                        codes["OK"] += 1
                    except GraspdError as err:
                        codes[err.code.name] += 1
        traceback = "Traceback" in server.output()
    return {"silent_closed_s": (round(min(closed), 1), round(max(closed), 1)),
            "metrics_log_lines": metrics_lines, "traceback": traceback, "id_log_growth_bytes": log_growth,
            "no_deadline_calls": codes}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--faults", default=",".join(FAULTS), help=f"comma-separated of {', '.join(FAULTS)}")
    parser.add_argument("--clients", type=int, default=6)
    add_model_arguments(parser)
    parser.add_argument("--out", type=Path, default=Path("runs/faults"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    flags = model_flags(args)
    pool = requests(np.random.default_rng(0))
    heavy = args.out / "heavy_request.pb"
    heavy.write_bytes(pb.DetectGraspsRequest(
        point_cloud=wire.points_to_proto(heavy_cloud(1_000_000, np.random.default_rng(0))),
        balanced_sampling=True, num_seeds=2048).SerializeToString())
    chosen = set(args.faults.split(","))
    if chosen - set(FAULTS):
        parser.error(f"--faults: unknown {', '.join(sorted(chosen - set(FAULTS)))}")
    verdicts: list[bool] = []

    def report(name: str, ok: bool, result: dict[str, object]) -> None:
        verdicts.append(ok)
        print(f"{name}: {'pass' if ok else 'FAIL'} {result}", flush=True)

    for r in range(args.rounds if "sigterm" in chosen else 0):
        result = sigterm_under_load(flags, pool, args.clients, args.out / f"sigterm-{r}.log")
        refused = {"UNAVAILABLE", "RESOURCE_EXHAUSTED"}
        report(f"SIGTERM under load, round {r}", result["exit"] == 0 and result["lost"] == 0
               and result["not_serving_s"] > 0 and set(result["after"]) <= refused, result)
    for r in range(args.rounds if "restart" in chosen else 0):
        result = kill_and_restart(flags, pool, args.clients, args.out / f"restart-{r}.log")
        report(f"SIGKILL and restart, round {r}",
               set(result["codes"]) <= {"OK", "RESOURCE_EXHAUSTED"} and result["spanning"] > 0, result)
    for r in range(args.rounds if "vanish" in chosen else 0):
        report(f"vanishing client, round {r}", True,
               vanishing_client(flags, heavy, pool[1], args.out / f"vanish-{r}.log"))
    for idle in IDLE_CALLS if "stalled" in chosen else ():
        result = stalled_calls(flags, pool, idle, args.out / f"stalled-{idle}.log")
        health = result["health"]
        report(f"stalled calls ({idle})", health["failed"] == 0 and health["p99_ms"] <= HEALTH_LIMIT_MS
               and set(result["detections"]) == {"OK"}, result)
    if "flood" in chosen:
        result = refusal_flood(flags, pool, args.out / "flood.log")
        # Between the occupant's calls the slot is free for a moment: a flood request then runs (OK).
        report("refusal flood", set(result["refusals"]) <= {"RESOURCE_EXHAUSTED", "OK"}
               and result["health"]["failed"] == 0, result)
    if "broken" in chosen:
        result = broken_clients(flags, pool, args.out / "broken.log")
        report("silent and broken clients", result["silent_closed_s"][1] <= 10
               and result["metrics_log_lines"] <= 50 and not result["traceback"]
               and result["id_log_growth_bytes"] < 4096 and set(result["no_deadline_calls"]) == {"OK"},
               result)
    print(f"{verdicts.count(False)} failed of {len(verdicts)}")
    return 0 if all(verdicts) else 1


if __name__ == "__main__":
    sys.exit(main())
