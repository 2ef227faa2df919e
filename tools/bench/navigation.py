"""Benchmark of navigation against the issue's targets: the demo's mission on ``robotd --sim``, 5 seeds.

    .venv/bin/python -m robotd.tools.bench.navigation [--seeds 0,1,2,3,4] [--keep DIR] [--json OUT]

For each seed, two ``robotd --sim --sim-args "--seed N"`` run the demo's mission at the same time
(:mod:`robotd.mission_trial`: follow the centreline to 8 m, turn around, back 0.4 m left of it to
1 m, turn around; cruise 0.5 m/s): one as shipped (vision on), one on odometry alone (vision off).
The simulator's wheel radii are off by +-2 % and its wheel base by 3 % (robotd-sim's defaults);
the seed sets the world, slip and image noise. From each recorded log
(:mod:`robotd.mission_summary`), against the truth: every goal reached; worst final lateral error
[<= 3 cm] and heading error [<= 2 deg]; worst along-corridor error as a share of the distance
driven [<= 1 %]; worst lateral tracking RMS while following [<= 3 cm]; collisions [none]; and
whether vision off ends worse (fewer goals reached, or a larger worst final lateral error).
A table per seed and over all seeds, with the machine's load average at start and end.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

from robotd.mission_report import describe_goal, stop_goal
from robotd.mission_summary import Check, MissionSummary, summarise, target_checks
from robotd.mission_trial import CRUISE_MPS, DEMO_MISSION, Trial, TrialError, run_trials, trial_config


@dataclass
class SeedResult:
    """One seed: the vision-on checks, the vision-off contrast, the logs' summaries."""

    seed: int
    checks: list[Check]
    off_worse: Check
    off_stop: str
    on: MissionSummary
    off: MissionSummary

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks) and self.off_worse.ok


def worst_lateral_m(summary: MissionSummary) -> float:
    return max((abs(g.lateral_m) for g in summary.goals if g.lateral_m is not None), default=0.0)


def contrast(on: MissionSummary, off: MissionSummary) -> Check:
    """Vision off ends worse: fewer goals reached, or a larger worst final lateral error."""
    reached_on, reached_off = (sum(g.reached for g in s.goals) for s in (on, off))
    lateral_on, lateral_off = worst_lateral_m(on), worst_lateral_m(off)
    worse = reached_off < reached_on or lateral_off > lateral_on
    return Check("vision off worse", f"{reached_off}/{len(DEMO_MISSION)} goals, lateral {lateral_off * 100:.1f} cm",
                 f"vs on: {reached_on}/{len(DEMO_MISSION)}, {lateral_on * 100:.1f} cm", worse)


def run_seed(seed: int, work_dir: Path) -> SeedResult:
    """The mission with vision on and off at once, for one simulator seed."""
    trials = [Trial(name, trial_config(vision), work_dir / f"seed-{seed}", sim_args=f"--seed {seed}")
              for name, vision in (("vision on", True), ("vision off", False))]
    results = run_trials(trials, DEMO_MISSION, CRUISE_MPS, staggered=True)
    for result in results:
        if result.error is not None:
            raise TrialError(f"seed {seed}, {result.trial.name}: {result.error}")
    on, off = (summarise(result.log()) for result in results)
    stopped = stop_goal(off)
    return SeedResult(seed, target_checks(on), contrast(on, off), "-" if stopped is None else describe_goal(stopped), on, off)


def _cell(check: Check) -> str:
    return check.measured if check.ok else f"**{check.measured}** (missed)"


def table(results: list[SeedResult], load: tuple[float, float]) -> str:
    """Markdown: a row per seed and the worst over all seeds, then where each vision-off run stopped."""
    names = [c.name for c in results[0].checks] + [results[0].off_worse.name]
    targets = [c.target for c in results[0].checks] + ["fewer goals or larger lateral error"]
    lines = ["| seed | " + " | ".join(names) + " | all targets |",
             "|---|" + "---|" * (len(names) + 1),
             "| target | " + " | ".join(targets) + " | |"]
    for r in results:
        cells = [_cell(c) for c in r.checks] + [_cell(r.off_worse)]
        lines.append(f"| {r.seed} | " + " | ".join(cells) + f" | {'yes' if r.ok else 'NO'} |")
    held = [sum(r.checks[k].ok for r in results) for k in range(len(results[0].checks))]
    held.append(sum(r.off_worse.ok for r in results))
    lines.append(f"| all {len(results)} | " + " | ".join(f"held in {n} of {len(results)}" for n in held)
                 + f" | {sum(r.ok for r in results)} of {len(results)} |")
    lines.append("")
    lines += [f"- seed {r.seed}, vision off: {r.off_stop}; its odometry vs truth: lateral RMS "
              f"{r.off.odometry['rms_lateral_m'] * 100:.1f} cm; vision on: fused lateral RMS "
              f"{r.on.fused['rms_lateral_m'] * 100:.2f} cm, yaw RMS {r.on.fused['rms_yaw_deg']:.2f} deg, "
              f"vision accepted {r.on.vision_accepted} of {r.on.vision_results}" for r in results]
    lines.append(f"- machine load (1-min average) at start / end: {load[0]:.2f} / {load[1]:.2f} on {os.cpu_count()} cores")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m robotd.tools.bench.navigation", description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", default="0,1,2,3,4", help="simulator seeds, comma-separated (default %(default)s)")
    parser.add_argument("--keep", type=Path, help="keep the configs, logs and daemon stderr here (default: a temporary directory)")
    parser.add_argument("--json", type=Path, help="also write the figures as JSON here")
    args = parser.parse_args(argv)
    try:
        seeds = [int(text) for text in args.seeds.split(",")]
    except ValueError:
        parser.error(f"--seeds must be integers separated by commas, got {args.seeds!r}")
    work_dir = args.keep or Path(tempfile.mkdtemp(prefix="robotd-bench-navigation-"))
    load_start = os.getloadavg()[0]
    results = []
    try:
        for seed in seeds:
            print(f"navigation: seed {seed}: the mission with vision on and off", file=sys.stderr, flush=True)
            results.append(run_seed(seed, work_dir))
    except TrialError as exc:
        print(f"bench navigation: {exc}", file=sys.stderr)
        return 1
    finally:
        if args.keep is None:
            shutil.rmtree(work_dir, ignore_errors=True)
    print(table(results, (load_start, os.getloadavg()[0])))
    if args.json:
        args.json.write_text(json.dumps([{"seed": r.seed, "ok": r.ok, "checks": [asdict(c) for c in r.checks],
                                          "off_worse": asdict(r.off_worse), "off_stop": r.off_stop,
                                          "on": asdict(r.on), "off": asdict(r.off)} for r in results],
                                        indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
