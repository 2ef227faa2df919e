"""``robotd``: the daemon's command line.

    robotd --config ROBOT.yaml                       on a robot
    robotd --sim [--config ROBOT.yaml] [--fault KIND[:ARG][@S] ...] [--sim-args "ROBOTD-SIM ARGS"]
    robotd --check-config ROBOT.yaml                 validate and exit (0 good, 2 bad)

Options: ``--log-level debug|info|warning|error`` (default info), ``--log-dir DIR`` (records there
instead of ``log.directory``). Logging goes to stderr; under systemd (``JOURNAL_STREAM`` set) each
line carries its syslog priority as ``<N>`` and no timestamp of its own (the journal adds both).

``--sim`` starts ``robotd-sim`` as a child (dies with the daemon), runs the real drivers against
its pty and camera stream, binds the API on free loopback ports and prints ``api.pub: ...``,
``api.cmd: ...``, ``truth: ...`` and then ``ready``. ``--sim-args`` is split like a shell line and
appended to the simulator's arguments (``--sim-args "--seed 3 --start-pose 0,0.6,0"``); with
``vision.enabled: false`` the simulator runs without its camera. Lines typed on its stdin go to the simulator
as faults (``unplug:1``, ``mcu-reset``, ``no-frames:2``, ...); ``stall:SECONDS`` instead blocks the
daemon's own event loop that long (a test of the watchdog). SIGTERM/SIGINT: wheels commanded to
zero, log flushed and closed, sockets closed, exit 0.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import shlex
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from robotd.config import ConfigError, RobotConfig, load_config
from robotd.errors import RobotdError

if TYPE_CHECKING:
    from robotd.simchild import SimChild, SimTruth

log = logging.getLogger("robotd")

_PRIORITIES = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}


class _JournalFormatter(logging.Formatter):
    """``<priority>name: message``: journald reads the priority prefix and stamps the time itself."""

    def format(self, record: logging.LogRecord) -> str:
        return f"<{_PRIORITIES.get(record.levelno, 6)}>{record.name}: {super().format(record)}"


def setup_logging(level: str, environ: Mapping[str, str] = os.environ) -> None:
    """stderr logging at ``level``; journald-friendly when ``JOURNAL_STREAM`` is set."""
    handler = logging.StreamHandler(sys.stderr)
    if environ.get("JOURNAL_STREAM"):
        handler.setFormatter(_JournalFormatter("%(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s robotd %(levelname)s %(name)s: %(message)s"))
    logging.basicConfig(level=getattr(logging, level.upper()), handlers=[handler], force=True)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="robotd", description="Corridor localisation daemon: encoders + camera "
                                     "-> fused pose over ZeroMQ, teleop with safety stops, recording.")
    parser.add_argument("--config", type=Path, help="robot config YAML (required without --sim)")
    parser.add_argument("--sim", action="store_true", help="run against a simulated robot (robotd-sim as a child)")
    parser.add_argument("--fault", action="append", default=[], metavar="KIND[:ARG][@S]",
                        help="with --sim: schedule a simulator fault (repeatable)")
    parser.add_argument("--sim-args", default="", metavar="ARGS",
                        help="with --sim: further robotd-sim arguments, split like a shell line "
                        "(e.g. \"--seed 3 --start-pose 0,0.6,0\")")
    parser.add_argument("--check-config", type=Path, metavar="FILE", help="validate FILE and exit")
    parser.add_argument("--log-level", default="info", choices=("debug", "info", "warning", "error"))
    parser.add_argument("--log-dir", type=Path, help="record into this directory (overrides log.directory)")
    return parser.parse_args(argv)


def check_config(path: Path) -> int:
    """``--check-config``: one line saying it is good, or naming the file and key at fault."""
    try:
        config = load_config(path)
        config.api.check_security(str(path))
    except ConfigError as exc:
        print(f"robotd: {exc}", file=sys.stderr)
        return 2
    print(f"{path}: ok")
    return 0


def _forward_stdin(loop: asyncio.AbstractEventLoop, inject: Callable[[str], None]) -> None:
    """``--sim``: each stdin line is a simulator fault, or ``stall:SECONDS`` for the daemon's loop."""
    for line in sys.stdin:
        text = line.strip()
        if text.startswith("stall:"):
            try:
                seconds = float(text.partition(":")[2])
            except ValueError:
                print(f"robotd: {text!r}: stall takes seconds, e.g. stall:2", file=sys.stderr)
                continue
            loop.call_soon_threadsafe(time.sleep, seconds)
        elif text:
            inject(text)


async def _serve(config: RobotConfig, mcu_url: str, camera_source: str, sim: SimChild | None,
                 truth: SimTruth | None) -> int:
    from robotd.app import Daemon
    from robotd.sdnotify import Notifier

    def print_line(text: str) -> None:
        print(text, flush=True)
        if truth is not None and text.startswith("api.cmd:"):
            print(f"truth: {truth.endpoint}", flush=True)

    daemon = Daemon(config, mcu_url, camera_source, sim=sim is not None, notifier=Notifier(), print_line=print_line,
                    truth=truth)
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(signum, daemon.stopping.set)
    if sim is not None:
        threading.Thread(target=_forward_stdin, args=(loop, sim.inject), name="stdin", daemon=True).start()
    return await daemon.run()


def _with_log_dir(config: RobotConfig, log_dir: Path | None) -> RobotConfig:
    if log_dir is None:
        return config
    return replace(config, log=replace(config.log, directory=str(log_dir.resolve())))


def run(args: argparse.Namespace) -> int:
    """The daemon as the flags ask; raises RobotdError (one line) when it cannot start."""
    if not args.sim:
        if args.config is None:
            raise ConfigError("--config ROBOT.yaml is required (or --sim for a simulated robot)")
        if args.fault or args.sim_args:
            raise ConfigError(f"{'--fault' if args.fault else '--sim-args'} needs --sim")
        config = _with_log_dir(load_config(args.config), args.log_dir)
        return asyncio.run(_serve(config, config.mcu.url, config.camera.source, None, None))
    from robotd.simchild import SimChild, SimTruth, parse_truth_params, write_default_config

    try:
        sim_args = shlex.split(args.sim_args)
    except ValueError as exc:
        raise ConfigError(f"--sim-args {args.sim_args!r}: {exc}") from None
    with tempfile.TemporaryDirectory(prefix="robotd-sim-config-") as tmp:
        path = args.config if args.config is not None else write_default_config(Path(tmp))
        config = _with_log_dir(load_config(path), args.log_dir)
        sim = SimChild(path, args.fault, sim_args, camera=config.vision.enabled)       # before any thread: it forks
        try:
            lines = sim.wait_ready()
            truth = SimTruth(lines["truth"], parse_truth_params(lines.get("truth_params"))) if "truth" in lines else None
            return asyncio.run(_serve(config, lines["mcu.url"], lines.get("camera.source", config.camera.source),
                                      sim, truth))
        finally:
            sim.terminate()


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``robotd``; the exit status (0 clean stop, 2 bad config or flags, 1 failure)."""
    args = parse_args(argv)
    setup_logging(args.log_level)
    if args.check_config is not None:
        return check_config(args.check_config)
    try:
        return run(args)
    except ConfigError as exc:
        print(f"robotd: {exc}", file=sys.stderr)
        return 2
    except RobotdError as exc:
        print(f"robotd: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
