"""The Quick-start demo: ``robotd --sim`` drives a corridor mission sent through its ZeroMQ API.

    ./run demo [--out DIR]

Two daemons drive at the same time, each ``robotd --sim`` (the real MCU driver over the simulator's pty, the
simulated camera, recording on; wheel radii off by +-2 % and the wheel base by 3 %, robotd-sim's
defaults), each driven by a client through the API (:mod:`robotd.mission_trial`): follow the
centreline to 8 m, turn around, come back 0.4 m left of it to 1 m, turn around. The vision-off
daemon starts when the vision-on one is ready (on a cold numba cache it then loads the
estimator's kernels the first one compiled).

- **vision on**: the daemon as shipped (camera, vision, the EKF estimating the wheel parameters);
- **vision off**: ``vision.enabled: false``, no limit on blind distance, wide uncertainty limits:
  odometry alone, with the nominal wheel parameters.

Progress is shown while they drive; at the end, from each recorded log
(:mod:`robotd.mission_summary`): each goal's final error against the truth, fused vs
odometry-only RMS, estimated vs true wheel parameters, vision acceptance, pose latency, the
issue's targets; where the vision-off robot stopped; plots (``robotd-dump plot``, goals marked);
the commands to replay a log (``robotd-replay``) and export it to MCAP.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import TextIO

from robotd.mission_report import describe_goal, format_summary, stop_goal, task_label
from robotd.mission_summary import MissionSummary, summarise, target_checks
from robotd.mission_trial import CRUISE_MPS, DEMO_MISSION, Trial, TrialRun, run_trials, trial_config
from robotd.tools.cli import ArgumentParser, CliError, run_main

PLAIN_PROGRESS_S = 4.0
"""Without a terminal, a progress line per run at most this often."""


class Progress:
    """Prints what the runs do: one line per goal event that matters; progress as a live line on a
    terminal (both runs side by side), else a plain line per run every :data:`PLAIN_PROGRESS_S`."""

    def __init__(self, stream: TextIO, t0_s: float) -> None:
        self.stream, self.t0_s = stream, t0_s
        self.live = stream.isatty()
        self._lock = threading.Lock()
        self._latest: dict[str, str] = {}
        self._printed_s: dict[str, float] = {}

    def line(self, text: str, ended: str | None = None) -> None:
        """Print ``text`` as a line of its own; ``ended``: that run's live progress is over."""
        with self._lock:
            clear = "\r\x1b[K" if self.live and self._latest else ""
            self._latest.pop(ended or "", None)
            print(f"{clear}[{time.monotonic() - self.t0_s:5.1f} s] {text}", file=self.stream, flush=True)
            self._redraw()

    def _redraw(self) -> None:
        if self.live and self._latest:
            width = shutil.get_terminal_size().columns - 1     # a wrapped line would not redraw in place
            print("\r\x1b[K" + " | ".join(self._latest.values())[:width], end="", file=self.stream, flush=True)

    def goal_event(self, label: str, number: int, body: dict) -> None:
        kind = body.get("kind")
        task = task_label(body["task"]) if isinstance(body.get("task"), dict) else "?"
        where = f"goal {number}/{len(DEMO_MISSION)} {task}"
        if kind == "goal_progress":
            self._progress(label, where, body)
            return
        if kind == "goal_accepted":
            self.line(f"{label}: {where}: accepted", ended=label)
        else:
            pose = ", ".join(f"{body[k]:+.2f}" for k in ("x_m", "y_m") if isinstance(body.get(k), float))
            cause = f" ({body['cause']})" if body.get("cause") else ""
            self.line(f"{label}: {where}: {str(kind).removeprefix('goal_')}{cause} at fused ({pose})", ended=label)

    def _progress(self, label: str, where: str, body: dict) -> None:
        to_go = body.get("distance_to_go_m")
        yaw_to_go = body.get("yaw_to_go_rad")
        lateral = body.get("lateral_error_m")
        parts = [f"{label}: {where}"]
        if isinstance(yaw_to_go, float):
            parts.append(f"{abs(yaw_to_go) * 57.29578:.0f} deg to turn")
        elif isinstance(to_go, float):
            parts.append(f"{to_go:.2f} m to go")
        if isinstance(lateral, float):
            parts.append(f"lateral {lateral * 100:+.1f} cm")
        text = ", ".join(parts)
        if self.live:
            with self._lock:
                self._latest[label] = text
                self._redraw()
        elif time.monotonic() - self._printed_s.get(label, 0.0) >= PLAIN_PROGRESS_S:
            self._printed_s[label] = time.monotonic()
            self.line(text)


def png_of(trial: Trial) -> Path:
    """Where the demo writes a trial's plot."""
    return trial.work_dir / f"{trial.directory.name}.png"


def start_plot(result: TrialRun, plots: dict[str, subprocess.Popen]) -> None:
    """``robotd-dump LOG plot`` of a trial whose daemon stopped, while the other one still drives."""
    if result.error is None:
        plots[result.trial.name] = subprocess.Popen(
            [sys.executable, "-m", "robotd.tools.dump_cli", str(result.log()), "plot", "-o", str(png_of(result.trial))],
            stdout=subprocess.DEVNULL)


def print_notes(result: TrialRun, progress: Progress) -> None:
    for goal_run in result.runs:
        if goal_run.note:
            progress.line(f"{result.trial.name}: goal {goal_run.goal_id} cancelled by the client: {goal_run.note}")


def report(on: TrialRun, off: TrialRun, on_summary: MissionSummary, off_summary: MissionSummary, out: Path) -> None:
    """The summary, the contrast with vision off, and where everything is."""
    print(f"\n=== vision on: {on.log()}", file=sys.stderr)
    print(format_summary(on_summary, target_checks(on_summary)), file=sys.stderr)
    print(f"\n=== vision off (odometry alone, nominal wheel parameters): {off.log()}", file=sys.stderr)
    stopped = stop_goal(off_summary)
    if stopped is None:
        print("no goal ended", file=sys.stderr)
    else:
        print(f"where it stopped: {describe_goal(stopped)}; collisions: "
              f"{'; '.join(off_summary.collisions) or 'none'}", file=sys.stderr)
        same = next((g for g in on_summary.goals if g.number == stopped.number), None)
        if same is not None:
            print(f"the same goal with vision on: {describe_goal(same)}", file=sys.stderr)
    print(f"its odometry vs truth: lateral RMS {off_summary.odometry['rms_lateral_m'] * 100:.1f} cm, "
          f"yaw RMS {off_summary.odometry['rms_yaw_deg']:.1f} deg over {off_summary.driven_m:.2f} m", file=sys.stderr)
    log = on.log()
    print(f"\nplots: {png_of(on.trial)} {png_of(off.trial)}\nreplay the log through vision and the EKF: .venv/bin/robotd-replay {log}"
          f"\nexport it for Foxglove: .venv/bin/robotd-dump {log} mcap -o {out / 'mission.mcap'}"
          f"\ninspect it: .venv/bin/robotd-dump {log} info", file=sys.stderr)


def run(argv: list[str] | None) -> None:
    parser = ArgumentParser(prog="./run demo", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("demo-output"), help="where to write everything")
    args = parser.parse_args(argv)
    t0_s = time.monotonic()
    trials = [Trial(name, trial_config(vision), args.out) for name, vision in (("vision on", True), ("vision off", False))]
    for trial in trials:
        shutil.rmtree(trial.directory, ignore_errors=True)     # no stale log of an earlier run
    progress = Progress(sys.stderr, t0_s)
    progress.line("starting robotd --sim with vision on, then with vision off when the first is ready (a first "
                  "run compiles the vision, renderer and estimator kernels: a minute or more on two cores; later "
                  "runs start in seconds)")
    plots: dict[str, subprocess.Popen] = {}

    def done(result: TrialRun) -> None:
        print_notes(result, progress)
        start_plot(result, plots)

    results = run_trials(trials, DEMO_MISSION, CRUISE_MPS, on_event=progress.goal_event, on_done=done, staggered=True,
                         on_ready=lambda trial: progress.line(f"{trial.name}: robotd --sim ready "
                                                              f"(api.cmd {trial.endpoints['api.cmd']})"))
    for result in results:
        if result.error is not None:
            raise CliError(f"{result.trial.name}: {result.error}")
    on, off = results
    summaries = summarise(on.log()), summarise(off.log())
    for name, plot in plots.items():
        if plot.wait():
            print(f"demo: robotd-dump plot of the {name} log failed with status {plot.returncode}", file=sys.stderr)
    report(on, off, *summaries, args.out)
    print(f"\ndemo: done in {time.monotonic() - t0_s:.0f} s", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``./run demo``; returns the exit status."""
    return run_main("demo", lambda: run(argv))


if __name__ == "__main__":
    sys.exit(main())
