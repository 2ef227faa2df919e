"""The replay demo: a simulated robot drives a corridor mission offline; robotd localises it.

    ./run demo-replay [--out DIR] [--duration-s 60]

(``./run demo`` drives a mission through a running ``robotd --sim`` instead: ``tools/demo.py``.)

It chains the project's own tools, exactly as a user would run them one by one: each step is the
tool's command (``python -m robotd.tools.NAME``) in a child process, so the demo uses nothing of the
tools but their command lines, and a failing step stops it with that tool's own message.

1. ``tools.make_sim_log``: the simulated plant (wheel radii and wheel base off their nominal values)
   drives lane changes and turn-arounds while the simulated camera renders the corridor; encoder
   samples, frames (JPEG, as a USB camera's MJPG stream delivers them, stamped with their exposure
   time and arriving after a processing latency) and the ground truth go into a robotd log.
2. ``robotd-replay``: vision on every frame and the EKF over the whole stream, as the daemon runs
   them; prints fused vs odometry-only errors against the truth.
3. ``robotd-dump plot``: the trajectory, lateral and yaw errors and the parameter estimates.
4. ``robotd-vision --overlay``: a few of the frames, measured one by one, with overlay pictures.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

from robotd.logfile import LogReader
from robotd.tools.cli import ArgumentParser, CliError, finite_float, run_main

OVERLAY_START_S = 20.0
"""Frames from here (or from half-way through a shorter mission) on, for 0.4 s, are measured one by
one with robotd-vision: at 20 s the default mission is in a lane change."""
OVERLAY_LENGTH_S = 0.4


def step(number: int, text: str) -> None:
    print(f"\n[{number}/4] {text}", file=sys.stderr, flush=True)


def run_tool(name: str, module: str, argv: list[str], stdout_path: Path | None = None) -> None:
    """Run ``python -m robotd.tools.MODULE ARGV`` (standard output into ``stdout_path`` if given);
    SystemExit when it fails (its own message is already on stderr)."""
    command = [sys.executable, "-m", f"robotd.tools.{module}", *argv]
    if stdout_path is None:
        status = subprocess.run(command).returncode
    else:
        with open(stdout_path, "w") as out:
            status = subprocess.run(command, stdout=out).returncode
    if status:
        raise SystemExit(f"demo-replay: {name} failed with status {status}")


def print_vision_vs_truth(mission: Path, frames_jsonl: Path, vision_jsonl: Path) -> None:
    """One line per frame: robotd-vision's yaw and lateral position beside the simulator's truth."""
    with LogReader(mission) as log:
        truth = np.array([(r.t_sensor_s, r.body["y_m"], r.body["yaw_rad"]) for r in log.records(["truth"])])
    capture_s = {Path(item["body"]["path"]).name: item["t_sensor_s"]
                 for item in map(json.loads, frames_jsonl.read_text().splitlines())}
    print(f"{'frame':>22} {'t_capture':>9} {'yaw_deg':>8} {'truth':>7} {'lateral_m':>9} {'truth':>7}  corners",
          file=sys.stderr)
    for result in map(json.loads, vision_jsonl.read_text().splitlines()):
        name = Path(result["image"]).name
        t_s = capture_s[name]
        y_true, yaw_true = (np.interp(t_s, truth[:, 0], truth[:, k]) for k in (1, 2))
        yaw = f"{result['yaw_deg']:8.2f}" if result["ok"] else f"{'-':>8}"
        lateral = f"{result['lateral_m']:9.3f}" if result["lateral_m"] is not None else f"{'-':>9}"
        print(f"{name:>22} {t_s:9.3f} {yaw} {math.degrees(yaw_true):7.2f} {lateral} {y_true:7.3f}  "
              f"{len(result['corners'])} {result['error'] or ''}", file=sys.stderr)


def run(argv: list[str] | None) -> None:
    """Run the four steps."""
    parser = ArgumentParser(prog="./run demo-replay", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("demo-output") / "replay", help="where to write everything")
    parser.add_argument("--duration-s", type=finite_float, default=60.0, help="length of the mission")
    args = parser.parse_args(argv)
    if not args.duration_s >= 2 * OVERLAY_LENGTH_S:
        raise CliError(f"--duration-s must be at least {2 * OVERLAY_LENGTH_S} s")
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    mission, replayed = out / "mission.log", out / "replayed.log"
    config, frames_dir = out / "robot.yaml", out / "frames"

    step(1, f"simulating a {args.duration_s:g} s corridor mission and rendering its camera -> {mission}")
    run_tool("make_sim_log", "make_sim_log",
             [str(mission), "--duration-s", str(args.duration_s), "--frame-encoding", "jpeg",
              "--config-out", str(config)])

    step(2, f"replaying it through vision and the EKF (robotd-replay) -> {out / 'poses.csv'}")
    run_tool("robotd-replay", "replay_cli",
             [str(mission), "--csv", str(out / "poses.csv"), "-o", str(replayed)])

    step(3, f"plotting truth, fused and odometry-only (robotd-dump plot) -> {out / 'trajectory.png'}")
    run_tool("robotd-dump plot", "dump_cli", [str(replayed), "plot", "-o", str(out / "trajectory.png")])

    step(4, f"single frames through robotd-vision with overlays -> {out / 'overlays'}")
    start_s = min(OVERLAY_START_S, args.duration_s / 2)
    end_s = start_s + OVERLAY_LENGTH_S
    run_tool("robotd-dump export", "dump_cli",
             [str(mission), "export", "--topics", "frame", "--start-s", str(start_s), "--end-s", str(end_s),
              "--frames-dir", str(frames_dir), "-o", str(out / "frames.jsonl")])
    images = sorted(str(p) for p in frames_dir.glob("*.png"))
    run_tool("robotd-vision", "vision_cli", images + ["--config", str(config), "--overlay", str(out / "overlays")],
             stdout_path=out / "vision.jsonl")
    print_vision_vs_truth(mission, out / "frames.jsonl", out / "vision.jsonl")

    print(f"\ndemo-replay: done. Open {out / 'trajectory.png'} and {out / 'overlays'}/; "
          f"inspect the log with: .venv/bin/robotd-dump {replayed} info", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``./run demo-replay``; returns the exit status."""
    return run_main("demo-replay", lambda: run(argv))


if __name__ == "__main__":
    sys.exit(main())
