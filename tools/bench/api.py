"""Benchmark of the API server alone (``robotd.server.ApiServer``): publish cost, request round trip, flood.

An ``ApiServer`` on free loopback ports runs on this process's asyncio loop; clients are separate
processes (spawned, so they do not share the GIL with the server):

1. **publish**: ``--messages`` pose bodies (with a 3x3 covariance, as the daemon publishes them)
   through ``ApiServer.publish``, timed call by call, with no subscriber, with one subscriber process
   that reads everything, and with one subscriber that never reads (its queues fill to the
   high-water marks, then PUB drops). Mean, p99 and the slowest single call, in microseconds.
2. **round trip**: a DEALER process sends ``--requests`` ``status`` requests one at a time (each waits
   for its reply); p50/p99 of the round trip in microseconds.
3. **flood**: a 200 Hz task on the server's loop (standing in for encoder handling) measures how late
   it wakes, first alone, then while a DEALER process floods ``status`` requests at ``--flood-rate-hz``
   (10 000/s). Lateness p50/p99/max in ms, and the requests answered per second.

    .venv/bin/python -m robotd.tools.bench.api [--messages 100000] [--requests 5000] [--flood-s 5] [--json OUT]

Figures depend on the machine and its load (the project's come from a shared 2-core machine).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing
import sys
import time
from typing import Any

import numpy as np
import zmq

from robotd import wire
from robotd.config import ApiSection
from robotd.server import ApiServer

_SPAWN = multiprocessing.get_context("spawn")
TICK_S = 0.005
POSE = {"x_m": 1.234567, "y_m": -0.0123, "yaw_rad": 0.0456, "k_r": 1.0012, "k_l": 0.9987, "k_b": 1.004,
        "cov": [[1e-4, 2e-6, 1e-7], [2e-6, 3e-5, 4e-7], [1e-7, 4e-7, 2e-6]]}


# ---------------------------------------------------------------------------- client processes
def _subscriber(endpoint: str, read: bool, ready: Any, done: Any, counted: Any) -> None:
    socket: zmq.Socket = zmq.Context.instance().socket(zmq.SUB)
    socket.subscribe(b"")
    socket.connect(endpoint)
    ready.set()
    n = 0
    while not done.is_set():
        if read and socket.poll(50):
            while True:
                try:
                    socket.recv_multipart(flags=zmq.NOBLOCK)
                except zmq.Again:
                    break
                n += 1
        elif not read:
            time.sleep(0.05)
    counted.value = n
    socket.close(linger=0)


def _round_trips(endpoint: str, n: int, out: Any) -> None:
    socket: zmq.Socket = zmq.Context.instance().socket(zmq.DEALER)
    socket.connect(endpoint)
    times_us = []
    for i in range(n):
        started = time.perf_counter()
        socket.send(wire.pack(wire.request_body(i, "status")))
        socket.recv()
        times_us.append((time.perf_counter() - started) * 1e6)
    out.put(times_us)
    socket.close(linger=0)


def _flood(endpoint: str, rate_hz: float, duration_s: float, out: Any) -> None:
    socket: zmq.Socket = zmq.Context.instance().socket(zmq.DEALER)
    socket.sndhwm = 100_000
    socket.connect(endpoint)
    body = wire.pack(wire.request_body(0, "status"))
    sent = replies = 0
    started = time.monotonic()
    while (elapsed := time.monotonic() - started) < duration_s:
        while sent < elapsed * rate_hz:
            socket.send(body)
            sent += 1
        while socket.poll(0):
            socket.recv()
            replies += 1
        time.sleep(0.001)
    deadline = time.monotonic() + 5.0
    while replies < sent and socket.poll(max(1, int((deadline - time.monotonic()) * 1000))):
        socket.recv()
        replies += 1
    out.put({"sent": sent, "replies": replies, "seconds": duration_s})
    socket.close(linger=0)


# ---------------------------------------------------------------------------- phases
def _percentiles(values: list[float]) -> dict[str, float]:
    array = np.asarray(values)
    return {"mean": float(array.mean()), "p50": float(np.percentile(array, 50)),
            "p99": float(np.percentile(array, 99)), "max": float(array.max())}


async def _publish_phase(server: ApiServer, pub: str, n: int, subscriber: str | None) -> dict[str, Any]:
    done, ready, counted = _SPAWN.Event(), _SPAWN.Event(), _SPAWN.Value("q", 0)
    process = None
    if subscriber is not None:
        process = _SPAWN.Process(target=_subscriber, args=(pub, subscriber == "reading", ready, done, counted))
        process.start()
        while not ready.is_set():
            await asyncio.sleep(0.05)
        await asyncio.sleep(0.5)  # the subscription reaches the PUB socket
    costs_us = []
    for i in range(n):
        started = time.perf_counter_ns()
        server.publish("pose", {"t_s": time.monotonic(), **POSE})
        costs_us.append((time.perf_counter_ns() - started) / 1000.0)
        if i % 1000 == 999:
            await asyncio.sleep(0)  # as the daemon's loop does between samples
    await asyncio.sleep(1.0)
    done.set()
    if process is not None:
        process.join(10)
    return {"subscriber": subscriber or "none", "messages": n, "received": counted.value,
            "cost_us": _percentiles(costs_us)}


async def _ticker(lateness_ms: list[float], stop: asyncio.Event) -> None:
    due = time.monotonic() + TICK_S
    while not stop.is_set():
        await asyncio.sleep(max(0.0, due - time.monotonic()))
        lateness_ms.append((time.monotonic() - due) * 1000.0)
        due += TICK_S


async def _lateness(seconds: float, flood: Any = None) -> list[float]:
    lateness_ms: list[float] = []
    stop = asyncio.Event()
    task = asyncio.create_task(_ticker(lateness_ms, stop))
    if flood is not None:
        flood.start()
    await asyncio.sleep(seconds)
    stop.set()
    await task
    return lateness_ms


async def _run(args: argparse.Namespace) -> dict[str, Any]:
    async def status(request: wire.Request) -> dict:
        return {"summary": "bench", "counters": server.counters()}

    api = ApiSection(pub_endpoint="tcp://127.0.0.1:*", cmd_endpoint="tcp://127.0.0.1:*",
                     receive_hwm_messages=1000, send_hwm_messages=1000)
    server = ApiServer(api, {"status": status})
    pub, cmd = await server.start()
    serving = asyncio.create_task(server.serve())
    try:
        figures: dict[str, Any] = {"publish": [await _publish_phase(server, pub, args.messages, kind)
                                               for kind in (None, "reading", "never-reading")]}
        out = _SPAWN.Queue()
        client = _SPAWN.Process(target=_round_trips, args=(cmd, args.requests, out))
        client.start()
        while out.empty():
            await asyncio.sleep(0.05)
        figures["round_trip_us"] = _percentiles(out.get())
        client.join(10)
        quiet = await _lateness(args.flood_s)
        flood = _SPAWN.Process(target=_flood, args=(cmd, args.flood_rate_hz, args.flood_s, out))
        flooded = await _lateness(args.flood_s, flood)
        while out.empty():
            await asyncio.sleep(0.05)
        flood.join(10)
        result = out.get()
        figures["flood"] = {"rate_hz": args.flood_rate_hz, "answered_per_s": result["replies"] / result["seconds"],
                            "sent": result["sent"], "replies": result["replies"],
                            "tick_lateness_ms_quiet": _percentiles(quiet),
                            "tick_lateness_ms_flooded": _percentiles(flooded), "server_counters": server.counters()}
        return figures
    finally:
        serving.cancel()
        await server.close()


def _print(figures: dict[str, Any]) -> None:
    for phase in figures["publish"]:
        cost = phase["cost_us"]
        print(f"publish, {phase['subscriber']:>13} subscriber: p50 {cost['p50']:.2f} us, mean {cost['mean']:.2f} us, "
              f"p99 {cost['p99']:.2f} us, "
              f"max {cost['max']:.0f} us ({phase['messages']} sent, {phase['received']} read)")
    trip = figures["round_trip_us"]
    print(f"request round trip: p50 {trip['p50']:.0f} us, p99 {trip['p99']:.0f} us, max {trip['max']:.0f} us")
    flood = figures["flood"]
    for label in ("quiet", "flooded"):
        late = flood[f"tick_lateness_ms_{label}"]
        print(f"200 Hz loop task lateness, {label:>7}: p50 {late['p50']:.2f} ms, p99 {late['p99']:.2f} ms, "
              f"max {late['max']:.2f} ms")
    print(f"flood at {flood['rate_hz']:.0f}/s: {flood['answered_per_s']:.0f} answered/s "
          f"({flood['replies']} of {flood['sent']})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m robotd.tools.bench.api", description=__doc__.split("\n\n")[0])
    parser.add_argument("--messages", type=int, default=100_000, help="publishes per publish phase")
    parser.add_argument("--requests", type=int, default=5000, help="sequential round trips")
    parser.add_argument("--flood-s", type=float, default=5.0, help="seconds of each lateness phase")
    parser.add_argument("--flood-rate-hz", type=float, default=10_000.0, help="flood request rate")
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args(argv)
    figures = asyncio.run(_run(args))
    _print(figures)
    if args.json:
        with open(args.json, "w") as out:
            json.dump(figures, out, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
