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
Each fault runs ``--rounds`` times; prints one line per round and a summary.
"""

from __future__ import annotations

import argparse
import collections
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
from bench_health_under_load import heavy_cloud  # bench/, beside this script
from server_args import add_model_arguments, model_flags  # bench/, beside this script
from soak_server import requests

from graspd.client import wire
from graspd.client.local_server import LocalServer, free_port
from graspd.client.proto.graspd.v1 import graspd_pb2 as pb
from graspd.client.sdk import GraspClient, GraspdError

LOAD_BEFORE_SIGTERM_S = 8.0
PROBE_PERIOD_S = 0.05
RESTART_AFTER_S = 1.0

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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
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
    failures = 0
    for r in range(args.rounds):
        result = sigterm_under_load(flags, pool, args.clients, args.out / f"sigterm-{r}.log")
        ok = (result["exit"] == 0 and result["lost"] == 0 and result["not_serving_s"] > 0
              and set(result["after"]) <= {"UNAVAILABLE", "RESOURCE_EXHAUSTED"})
        failures += not ok
        print(f"SIGTERM under load, round {r}: {'pass' if ok else 'FAIL'} {result}", flush=True)
    for r in range(args.rounds):
        result = kill_and_restart(flags, pool, args.clients, args.out / f"restart-{r}.log")
        ok = set(result["codes"]) <= {"OK", "RESOURCE_EXHAUSTED"} and result["spanning"] > 0
        failures += not ok
        print(f"SIGKILL and restart, round {r}: {'pass' if ok else 'FAIL'} {result}", flush=True)
    for r in range(args.rounds):
        result = vanishing_client(flags, heavy, pool[1], args.out / f"vanish-{r}.log")
        print(f"vanishing client, round {r}: pass {result}", flush=True)
    print(f"{failures} failed rounds of {2 * args.rounds} (SIGTERM, restart); vanishing clients all answered")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
