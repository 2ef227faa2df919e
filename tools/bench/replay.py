"""Benchmark robotd-replay: speed relative to real time, with vision and with vision results.

    python -m robotd.tools.bench.replay [--duration-s 600] [--encoder-hz 1000] [--fps 30] [--render-hz 1]

1. Simulates a run (:mod:`robotd.simlog`) with 1 kHz encoders and 30 fps 640x480 raw frames.
   Rendering costs far more than vision, so by default a new image is rendered once per second of
   simulated time and repeated for the frames in between (``--render-hz``); vision still measures
   every frame, which is what the benchmark times.
2. Replays it with vision (``robotd-replay LOG -o OUT``): real-time factor = duration / wall time.
3. Keeps only the encoder, vision and truth records of that output (vision results instead of
   frames) and replays that: the estimator alone, with the recorded vision results; then again
   with a CSV, and with a CSV and an output log.
Prints the sizes of both logs and both factors (targets: >= 10x and >= 200x).
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

from robotd import records
from robotd.config import config_from_dict
from robotd.fusion.estimator import Estimator
from robotd.logfile import LogReader, LogWriter, copy_log
from robotd.simchild import default_config
from robotd.simlog import NativeSink, SimSettings, simulate, true_scales
from robotd.tools import replay_cli


def timed_replay(argv: list[str]) -> tuple[float, float]:
    """(wall time, CPU time) of one in-process replay, seconds. On a shared machine the CPU time
    is the fairer figure: it is what one free core would take."""
    wall, cpu = time.perf_counter(), time.process_time()
    status = replay_cli.main(argv)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    if status != 0:
        raise SystemExit(f"bench_replay: robotd-replay {' '.join(argv)} failed with status {status}")
    return wall, cpu


def breakdown(results_log: Path) -> dict[str, float]:
    """CPU seconds per encoder sample of the parts of a vision-results replay, measured alone:
    ``read`` (LogReader.records over the log), ``read_stream`` (LogReader.stream, encoder
    records in blocks: the replay's path), ``estimator`` (``add_encoder`` per sample and
    ``add_vision``), ``estimator_batched`` (``add_encoders`` per run between vision records, the
    replay's path); plus ``encoders``, the number of samples. What robotd-replay adds on top is
    parsing, bookkeeping and outputs."""
    cpu = time.process_time()
    with LogReader(results_log) as log:
        stream = list(log)
        config = config_from_dict((log.header or {})["config"])
    read_s = time.process_time() - cpu
    with LogReader(results_log) as log:
        for _ in log.stream(block_records=100):   # compile or load the scanner before timing
            break
    cpu = time.process_time()
    with LogReader(results_log) as log:
        for _ in log.stream():
            pass
    stream_s = time.process_time() - cpu

    def per_sample(records_in: list) -> None:
        estimator = Estimator(config.fusion)
        for record in records_in:
            if record.topic == "encoder":
                estimator.add_encoder(record.t_sensor_s, record.body["left_ticks"], record.body["right_ticks"])
            elif record.topic == "vision" and (fix := records.parse_vision(record.body)) is not None:
                estimator.add_vision(record.t_sensor_s, *fix)

    def batched(records_in: list) -> None:
        estimator, run = Estimator(config.fusion), []
        for record in records_in:
            if record.topic == "encoder":
                run.append((record.t_sensor_s, record.body["left_ticks"], record.body["right_ticks"]))
            elif record.topic == "vision" and (fix := records.parse_vision(record.body)) is not None:
                if run:
                    estimator.add_encoders(*zip(*run))
                    run = []
                estimator.add_vision(record.t_sensor_s, *fix)
        if run:
            estimator.add_encoders(*zip(*run))

    encoders = sum(record.topic == "encoder" for record in stream)
    figures = {"read": read_s / encoders, "read_stream": stream_s / encoders, "encoders": encoders}
    for name, feed in (("estimator", per_sample), ("estimator_batched", batched)):
        feed(stream[:3000])   # load the compiled kernels before timing
        best = math.inf
        for _ in range(3):
            cpu = time.process_time()
            feed(stream)
            best = min(best, time.process_time() - cpu)
        figures[name] = best / encoders
    return figures


def writer_cost(directory: Path, records_n: int = 200_000) -> dict[str, float]:
    """CPU seconds per encoder record of LogWriter, best of 3: ``per_record`` (flush_each_record,
    one write per record) and ``buffered`` (one write per MiB)."""
    body = records.encoder_body(12345, 67890, 7, 123456)
    costs = {}
    for name, flush_each in (("per_record", True), ("buffered", False)):
        best = math.inf
        for _ in range(3):
            cpu = time.process_time()
            with LogWriter(directory / "writer.log", {}, flush_each_record=flush_each) as log:
                for i in range(records_n):
                    log.write("encoder", 0.001 * i, body, 0.001 * i)
            best = min(best, time.process_time() - cpu)
        costs[name] = best / records_n
    return costs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench_replay", description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration-s", type=float, default=600.0)
    parser.add_argument("--encoder-hz", type=float, default=1000.0)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--render-hz", type=float, default=1.0)
    parser.add_argument("--width-px", type=int, default=640)
    parser.add_argument("--height-px", type=int, default=480)
    parser.add_argument("--workdir", type=Path, help="keep the logs here (default: a temporary directory)")
    args = parser.parse_args(argv)
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="robotd-bench-"))
    workdir.mkdir(parents=True, exist_ok=True)
    try:
        frames_log, results_log = workdir / "frames.log", workdir / "vision_results.log"
        replayed = workdir / "replayed.log"
        settings = SimSettings(duration_s=args.duration_s, encoder_hz=args.encoder_hz, fps=args.fps,
                               render_hz=args.render_hz, width_px=args.width_px, height_px=args.height_px)
        start = time.perf_counter()
        config = default_config(args.width_px, args.height_px)
        sink = NativeSink(frames_log, config, {"truth_params": true_scales(settings)}, "mono8")
        try:
            counts = simulate(settings, sink, config)
        finally:
            sink.close()
        print(f"generated {frames_log.name} in {time.perf_counter() - start:.1f} s: "
              f"{counts['encoder']} encoder samples, {counts['frame']} frames "
              f"({counts['rendered']} rendered), {frames_log.stat().st_size / 1e6:.1f} MB", flush=True)

        with_vision = timed_replay([str(frames_log), "-o", str(replayed)])
        copy_log(replayed, results_log, {"encoder", "vision", "truth"})
        results = min(timed_replay([str(results_log)]) for _ in range(3))
        with_csv = timed_replay([str(results_log), "--csv", str(workdir / "poses.csv")])
        with_outputs = timed_replay([str(results_log), "--csv", str(workdir / "poses.csv"),
                                     "-o", str(workdir / "results_replayed.log")])
        print(f"\n{'input':<28}{'size_MB':>9}{'wall_s':>9}{'cpu_s':>9}{'x_realtime_wall':>17}"
              f"{'x_realtime_cpu':>16}{'target':>8}")
        for name, path, (wall, cpu), target in (("frames (vision included)", frames_log, with_vision, 10),
                                                ("vision results instead", results_log, results, 200),
                                                ("  the same, --csv", results_log, with_csv, 200),
                                                ("  the same, --csv and -o", results_log, with_outputs, 200)):
            print(f"{name:<28}{path.stat().st_size / 1e6:>9.1f}{wall:>9.2f}{cpu:>9.2f}"
                  f"{args.duration_s / wall:>17.1f}{args.duration_s / cpu:>16.1f}{target:>7}x")
        parts = breakdown(results_log)
        print(f"vision results log, CPU per encoder sample: reading {1e6 * parts['read']:.1f} us "
              f"(records), {1e6 * parts['read_stream']:.1f} us (stream, encoder blocks), "
              f"estimator alone {1e6 * parts['estimator']:.1f} us per sample (add_encoder), "
              f"{1e6 * parts['estimator_batched']:.1f} us batched (add_encoders)")
        writer = writer_cost(workdir)
        print(f"LogWriter, CPU per encoder record: {1e6 * writer['per_record']:.2f} us flushed per record, "
              f"{1e6 * writer['buffered']:.2f} us buffered")
        print(f"\nper frame (vision + its share of the estimator), CPU: "
              f"{1e3 * with_vision[1] / max(1, counts['frame']):.2f} ms; per encoder sample without "
              f"frames, CPU: {1e6 * results[1] / max(1, counts['encoder']):.1f} us")
    finally:
        if args.workdir is None:
            shutil.rmtree(workdir, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
