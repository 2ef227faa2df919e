"""Make a simulated run: a robot driving a mission in a rendered corridor, written as a robotd log
or as JSON Lines + PNG frames (the replay tool's import format).

    python -m robotd.tools.make_sim_log run.log   [--duration-s 60] [--encoder-hz 1000] [--fps 30] ...
    python -m robotd.tools.make_sim_log run.jsonl [...]          # frames go to run_frames/*.png

The run itself is :func:`robotd.simlog.simulate` (plant, mission, renderer; see there). Output is a
deterministic function of the arguments, written to a temporary file renamed when complete. Exit
status as for every robotd tool (:mod:`robotd.tools.cli`): 2 for bad arguments, 1 when the output
cannot be written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from robotd import records
from robotd.simchild import default_config
from robotd.simlog import SimSettings, write_run
from robotd.tools.cli import ArgumentParser, CliError, finite_float, open_output, output_path, refuse_overlap, run_main

PROG = "make_sim_log"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    parser.add_argument("output", type=Path, help="OUT.log (native) or OUT.jsonl (+ OUT_frames/)")
    d = SimSettings()
    parser.add_argument("--duration-s", type=finite_float, default=d.duration_s)
    parser.add_argument("--encoder-hz", type=finite_float, default=d.encoder_hz)
    parser.add_argument("--fps", type=finite_float, default=d.fps, help="camera frame rate (0: no frames)")
    parser.add_argument("--render-hz", type=finite_float, default=None,
                        help="render a new image at most this often and repeat it for the frames in "
                             "between (default: every frame); only for speed benchmarks")
    parser.add_argument("--truth-hz", type=finite_float, default=d.truth_hz)
    parser.add_argument("--latency-s", type=finite_float, default=d.latency_s,
                        help="vision processing latency: a frame's record follows the encoder samples of this span")
    parser.add_argument("--width-px", type=int, default=d.width_px)
    parser.add_argument("--height-px", type=int, default=d.height_px)
    parser.add_argument("--right-radius-error", type=finite_float, default=d.right_radius_error,
                        help="true right wheel radius / nominal - 1")
    parser.add_argument("--left-radius-error", type=finite_float, default=d.left_radius_error)
    parser.add_argument("--wheel-base-error", type=finite_float, default=d.wheel_base_error,
                        help="true wheel base / nominal - 1")
    parser.add_argument("--slip-std", type=finite_float, default=d.slip_std)
    parser.add_argument("--noise-std", type=finite_float, default=d.noise_std, help="image sensor noise, grey levels")
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--frame-encoding", choices=records.FRAME_ENCODINGS, default=d.frame_encoding,
                        help="native log only: how frames are stored")
    parser.add_argument("--config-out", type=Path,
                        help="also write the nominal config here as YAML (with the calibration inline)")
    return parser.parse_args(argv)


def run(args: argparse.Namespace) -> None:
    settings = SimSettings(**{k: v for k, v in vars(args).items() if k not in ("output", "config_out")})
    for name in ("duration_s", "encoder_hz", "truth_hz", "width_px", "height_px"):
        if not getattr(settings, name) > 0:
            raise CliError(f"--{name.replace('_', '-')} must be > 0")
    if settings.fps < 0 or settings.latency_s < 0:
        raise CliError("--fps and --latency-s must be >= 0")
    refuse_overlap({}, {"the output": args.output, "the --config-out file": args.config_out})
    config = default_config(settings.width_px, settings.height_px)
    with output_path(args.output) as target:
        try:
            counts = write_run(target, settings, config, args.output.with_name(args.output.stem + "_frames"),
                               {"source": "robotd.tools.make_sim_log"})
        except ValueError as exc:       # settings the plant or the renderer cannot take
            raise CliError(str(exc)) from None
    if args.config_out is not None:
        with open_output(args.config_out) as out:
            out.write(yaml.safe_dump(config, sort_keys=False))
    print(f"{PROG}: wrote {args.output}: " + ", ".join(f"{v} {k}" for k, v in counts.items()), file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    return run_main(PROG, lambda: run(parse_args(argv)))


if __name__ == "__main__":
    sys.exit(main())
