"""robotd-replay: run vision and the estimator over a recorded run, as fast as the CPU allows.

    robotd-replay INPUT [--config ROBOT.yaml] [--csv POSES.csv] [-o OUT.log] [--logged-vision]

INPUT is a robotd log or a JSON Lines file (``.jsonl``) with one record per line:

    {"topic": "header", "config": {...}}                     optional, first line only
    {"topic": "encoder", "t": s, "left": ticks, "right": ticks}
    {"topic": "frame", "t": s_received, "t_capture": s, "path": "relative/to/the/jsonl.png"}
    {"topic": "truth", "t": s, "x": m, "y": m, "yaw": rad}

Records are processed in file order, which is the order the daemon received them: a frame is
measured (``VisionPipeline.measure`` with the filter's prior at its exposure time) when its record
is reached, and the result goes to the estimator then, to be applied at the exposure time (the
delayed path of the daemon). A log's recorded ``vision`` records are used for images it has no
frame for (or for all, with ``--logged-vision``). The output is a deterministic function of the
input and the config: no wall-clock time is written anywhere.

Outputs: ``--csv`` one row per estimate (after each accepted encoder sample); ``-o`` a robotd log
with the input records plus fresh ``vision``, ``pose`` and ``odom`` records; a summary on stderr
(counts, vision decisions and, with truth records, RMS and max errors of the fused and of the
odometry-only pose). Bad records (not JSON, a missing key, a number that is not finite or a time
beyond +-2**34 s, an integer beyond 64 bits) are reported with file and line (or log offset),
skipped and counted, and never reach an output. Outputs are written to temporary files renamed
when the replay is complete; an output that is an input (or the other output) is refused.
Exit status (``robotd.tools.cli``): 0 also when bad records were skipped, 2 when the run cannot
start (bad flags, missing or unusable input, bad config), 1 when an output cannot be written.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

import robotd
from robotd import records
from robotd.config import ConfigError, RobotConfig, config_from_dict, load_config
from robotd.factory import build_localiser, build_pipeline
from robotd.fusion.estimator import EncoderRun, VisionDecision
from robotd.logfile import MAX_TIME_S, EncoderBlock, LogFormatError, LogReader, LogWriter, Record
from robotd.records import RecordError
from robotd.tools.cli import (
    ArgumentParser,
    CliError,
    ErrorKinds,
    Overlap,
    Progress,
    open_output,
    output_path,
    refuse_overlap,
    regular_input,
    run_main,
)
from robotd.truth import pose_errors, truth_params

PROG = "robotd-replay"

CSV_COLUMNS = ("t", "x", "y", "yaw", "cov_xx", "cov_yy", "cov_yawyaw", "k_r", "k_l", "k_b",
               "odom_x", "odom_y", "odom_yaw")
MAX_ERRORS_SHOWN = 20
"""Bad-input messages printed before the rest are only counted (a broken file can have millions)."""

# Input topics that replay recomputes instead of copying to the output log.
_RECOMPUTED = frozenset({"pose", "odom", "vision"})


# --- inputs --------------------------------------------------------------------------------------

@dataclasses.dataclass
class Source:
    """An opened input: its header (config and metadata, if any) and its records."""

    name: str
    header: dict | None
    base_dir: Path
    size_bytes: int
    records: Iterator[Record | EncoderBlock | RecordError]
    where: Callable[[Record], str]
    damage_count: Callable[[], int] = lambda: 0


def open_native(path: Path) -> Source:
    """Open a robotd log (its records are read lazily, damaged ranges skipped and counted)."""
    try:
        log = LogReader(path)
    except LogFormatError as exc:
        raise CliError(str(exc)) from None

    def stream() -> Iterator[Record | EncoderBlock]:
        with log:
            yield from log.stream()

    return Source(str(path), log.header, path.parent, log.size_bytes, stream(),
                  lambda record: f"{path}: record seq {record.seq} at offset {record.offset}",
                  lambda: len(log.damage))


def open_jsonl(path: Path) -> Source:
    """Open a JSON Lines run; an optional first line ``{"topic": "header", "config": ...}`` is its header."""
    try:
        handle = open(path, "rb")
    except OSError as exc:
        raise CliError(f"{path}: cannot open: {exc.strerror or exc}") from None
    size = path.stat().st_size
    if not size:
        handle.close()
        raise CliError(f"{path}: empty file, no records to replay")
    first = handle.readline()
    header = _jsonl_header(first, path)
    if header is not None:
        start_line, pending = 2, []
    else:
        start_line, pending = 1, [first]

    def lines() -> Iterator[bytes]:
        yield from pending
        yield from handle

    def stream() -> Iterator[Record | RecordError]:
        with handle:
            offset = 0 if pending else len(first)
            for number, line in enumerate(lines(), start=start_line):
                where = f"{path}:{number}"
                record_offset, offset = offset, offset + len(line)
                if not line.strip():
                    continue
                try:
                    yield jsonl_record(line, where, number - 1, record_offset, path.parent)
                except RecordError as exc:
                    yield exc

    # a JSON Lines record's seq is its line number - 1
    return Source(str(path), header, path.parent, size, stream(), lambda record: f"{path}:{record.seq + 1}")


def _jsonl_header(first: bytes, path: Path) -> dict | None:
    """The header of a JSON Lines run from its first line, or None when that line is a record."""
    try:
        item = json.loads(first) if first.strip() else None
    except (ValueError, RecursionError):
        return None
    if not (isinstance(item, dict) and item.get("topic") == "header"):
        return None
    header = {key: value for key, value in item.items() if key != "topic"}
    if not isinstance(header.get("config"), dict):
        raise CliError(f"{path}:1: header line lacks a 'config' mapping")
    return header


def _number(item: dict, key: str, where: str, topic: str, integer: bool = False, time: bool = False) -> Any:
    """A number of a JSON Lines record: finite; an integer within 64 bits; a time within +-MAX_TIME_S."""
    if key not in item:
        raise RecordError(f"{where}: {topic} record lacks key '{key}'")
    value = item[key]
    ok = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok:
        kind = "an integer" if integer else "a number"
        raise RecordError(f"{where}: {topic} key '{key}' must be {kind}, got {value!r:.40}")
    records.check_number(value, f"{where}: {topic} key '{key}'")
    if integer:
        return value
    value = float(value)
    if time and not abs(value) < MAX_TIME_S:
        raise RecordError(f"{where}: {topic} key '{key}' must be a time within +-2**34 s, got {value!r}")
    return value


def jsonl_record(line: bytes, where: str, seq: int, offset: int, base_dir: Path) -> Record:
    """One JSON Lines record as a :class:`Record` with a native body (frames keep their path).

    Raises
    ------
    RecordError
        Naming ``where`` (file:line) and the key at fault.
    """
    try:
        item = json.loads(line)
    except RecursionError:
        raise RecordError(f"{where}: JSON nested too deeply") from None
    except ValueError as exc:
        raise RecordError(f"{where}: not valid JSON ({exc})") from None
    if not isinstance(item, dict):
        raise RecordError(f"{where}: expected a JSON object, got {type(item).__name__}")
    topic = item.get("topic")
    if topic == "encoder":
        t = _number(item, "t", where, topic, time=True)
        body = records.encoder_body(_number(item, "left", where, topic, True),
                                    _number(item, "right", where, topic, True))
        return Record(topic, t, t, seq, body, offset)
    if topic == "frame":
        t = _number(item, "t", where, topic, time=True)
        t_capture = _number(item, "t_capture", where, topic, time=True)
        path = item.get("path")
        if not isinstance(path, str) or not path or "\0" in path:
            raise RecordError(f"{where}: frame record lacks key 'path' (an image file relative to the jsonl)")
        return Record(topic, t, t_capture, seq, {"path": str(base_dir / path)}, offset)
    if topic == "truth":
        t = _number(item, "t", where, topic, time=True)
        body = records.planar_pose_body(*(_number(item, k, where, topic) for k in ("x", "y", "yaw")))
        return Record(topic, t, t, seq, body, offset)
    if topic == "header":
        raise RecordError(f"{where}: a header line is only allowed as the first line")
    raise RecordError(f"{where}: unknown topic {str(topic)!r:.40} (expected encoder, frame or truth)")


def load_frame(record: Record) -> tuple[np.ndarray, dict]:
    """The grey image of a frame record and the frame body to store in an output log."""
    if "path" in record.body:  # from JSON Lines
        from robotd.drivers.camera.image_codec import ImageError, read_image_file

        path = record.body["path"]
        try:   # the header's size is checked before any pixel is decoded (decompression bombs)
            image = read_image_file(path)
        except ImageError as exc:
            raise RecordError(f"cannot read frame image '{path}': {exc}") from None
        return image, records.frame_body(image, "png")
    return records.decode_frame(record.body), record.body


# --- the replay ----------------------------------------------------------------------------------

_CSV_ROW = ",".join(["%r"] * len(CSV_COLUMNS)) + "\n"
"""One CSV row: every value as Python's shortest round-trip repr (so the CSV reads back exactly)."""


def csv_rows(run: EncoderRun) -> str:
    """The CSV rows of a run of estimates, in :data:`CSV_COLUMNS` order, as one string."""
    covs = run.cov.diagonal(axis1=1, axis2=2)
    table = np.concatenate((run.t_s[:, None], run.state[:, :3], covs[:, :3], run.state[:, 3:],
                            run.odom_pose), axis=1)
    return "".join([_CSV_ROW % tuple(row) for row in table.tolist()])


class Replay:
    """Feeds records to vision and the estimator; writes the CSV rows and output log records.

    Parameters
    ----------
    config : RobotConfig
    csv_out : text stream or None
    log_out : LogWriter or None
    logged_vision : bool
        Use recorded vision results and skip frames.
    overlap : Overlap, optional
        The run's inputs and outputs: a JSON Lines frame image that is an output is refused.
    """

    def __init__(self, config: RobotConfig, csv_out: IO[str] | None, log_out: LogWriter | None,
                 logged_vision: bool, overlap: Overlap | None = None) -> None:
        self.config = config
        self.overlap = overlap
        self.localiser = build_localiser(config)
        self.log_out = log_out
        self.logged_vision = logged_vision
        self.csv_out = csv_out
        if csv_out is not None:
            csv_out.write(",".join(CSV_COLUMNS) + "\n")
        self._pipeline = None
        self._measured_captures: set[float] = set()
        self.counts: Counter[str] = Counter()
        self.decisions: Counter[str] = Counter()
        self.vision_errors = ErrorKinds()
        # Encoder input waiting for the next frame or vision record, fed to the estimator as one
        # run: records (record, left, right) and blocks (EncoderBlock, None, None); with an output
        # log, the copied records between them too (record, None, None), so it keeps the input's order.
        self._pending: list[tuple[Record | EncoderBlock, int | None, int | None]] = []
        self._est_t: list[np.ndarray] = []          # per run: (k,) times, (k, 3) fused and odometry poses
        self._est_fused: list[np.ndarray] = []
        self._est_odom: list[np.ndarray] = []
        self.truth_t: list[float] = []
        self.truth: list[tuple[float, float, float]] = []

    @property
    def pipeline(self):
        """The vision pipeline, built on the first frame (vision-free replays never load it)."""
        if self._pipeline is None:
            self._pipeline = build_pipeline(self.config)
        return self._pipeline

    def feed(self, record: Record) -> None:
        """Process one input record (raises :class:`RecordError` for a bad one, without location).

        Encoder records are checked at once but reach the estimator (and the outputs) in runs,
        when the next other record comes or at :meth:`finish`: the order of everything written
        is the order of the input.
        """
        topic = record.topic
        if topic == "encoder":
            body = record.body
            left, right = body.get("left_ticks"), body.get("right_ticks")
            if type(left) is not int or type(right) is not int:    # the check, inline at 1 kHz
                left, right = records.parse_encoder(body)           # raises, naming the key
            self._pending.append((record, left, right))
            return          # counted in flush
        elif topic == "frame" or topic == "vision":
            if topic == "frame" and self.overlap is not None and "path" in record.body:
                self.overlap.check_input(Path(record.body["path"]), "this frame image")
            self.flush()    # vision needs the estimator up to date
            if topic == "frame":
                self._frame(record)
            else:
                self._logged_vision(record)
        elif topic == "event":
            self.flush()    # the event acted on the filter after the encoder samples before it
            self.localiser.apply_event(str(record.body.get("kind")), record.body)
            self._hold(record)
        elif topic == "truth":
            x, y, yaw = records.parse_planar_pose(record.body, "truth")
            self.truth_t.append(record.t_host_s if record.t_sensor_s is None else record.t_sensor_s)
            self.truth.append((x, y, yaw))
            self._hold(record)
        elif topic not in _RECOMPUTED:
            self._hold(record)
        self.counts[record.topic] += 1

    def _copy(self, record: Record, body: dict | None = None) -> None:
        if self.log_out is not None:
            self.log_out.write(record.topic, record.t_host_s, record.body if body is None else body,
                               record.t_sensor_s)

    def feed_encoders(self, block: EncoderBlock) -> None:
        """Process a block of intact encoder records (from :meth:`LogReader.stream`)."""
        self._pending.append((block, None, None))

    def _hold(self, record: Record) -> None:
        """Queue a record that is only copied to the output log, behind the waiting encoder records."""
        if self.log_out is not None:
            self._pending.append((record, None, None))

    def finish(self) -> None:
        """Process the encoder records still waiting (call once after the last record)."""
        self.flush()

    def flush(self) -> None:
        """Feed the waiting encoder records to the estimator as one run and write their outputs."""
        if not self._pending:
            return
        pending, self._pending = self._pending, []
        times: list[float] = []
        lefts: list[int] = []
        rights: list[int] = []
        for item, left, right in pending:
            if isinstance(item, EncoderBlock):
                times += item.t_sensor_s.tolist()
                lefts += item.left_ticks.tolist()
                rights += item.right_ticks.tolist()
            elif left is not None and right is not None:
                times.append(item.t_host_s if item.t_sensor_s is None else item.t_sensor_s)
                lefts.append(left)
                rights.append(right)
        if not times and self.log_out is None:
            return
        self.counts["encoder"] += len(times)
        run = self.localiser.add_encoders(times, lefts, rights)
        self.counts["encoder_rejected"] += len(times) - len(run)
        if len(run):
            self._est_t.append(run.t_s)
            self._est_fused.append(run.state[:, :3])
            self._est_odom.append(run.odom_pose)
        if self.csv_out is not None and len(run):
            self.csv_out.write(csv_rows(run))
        if self.log_out is not None:
            self._write_encoder_outputs(pending, run)

    def _write_encoder_outputs(self, pending: list[tuple[Record | EncoderBlock, int | None, int | None]],
                               run: EncoderRun) -> None:
        """The waiting records in input order, each accepted encoder record followed by the pose
        and odom records of its estimate."""
        states, odoms, covs = run.state.tolist(), run.odom_pose.tolist(), run.cov.tolist()
        times = run.t_s.tolist()
        accepted = iter(run.accepted.tolist())
        if self.log_out is None:
            return
        write = self.log_out.write
        k = 0

        def estimate_records(t_host_s: float) -> None:
            nonlocal k
            write("pose", t_host_s, records.state_pose_body(states[k], covs[k]), times[k])
            write("odom", t_host_s, records.planar_pose_body(*odoms[k]), times[k])
            k += 1

        for item, left, _ in pending:
            if isinstance(item, EncoderBlock):
                for t_host_s, t_sensor_s, body in zip(item.t_host_s.tolist(), item.t_sensor_s.tolist(),
                                                      item.bodies()):
                    write("encoder", t_host_s, body, t_sensor_s)
                    if next(accepted):
                        estimate_records(t_host_s)
                continue
            write(item.topic, item.t_host_s, item.body, item.t_sensor_s)
            if left is not None and next(accepted):
                estimate_records(item.t_host_s)

    def _frame(self, record: Record) -> None:
        if self.logged_vision:
            self._copy(record)
            return
        image, body = load_frame(record)
        self._copy(record, body)
        t_capture = record.t_host_s if record.t_sensor_s is None else record.t_sensor_s
        self._measured_captures.add(t_capture)
        measurement, decision = self.localiser.frame(self.pipeline, image, t_capture)
        self._count(decision, measurement.error)
        if self.log_out is not None:
            self.log_out.write("vision", record.t_host_s,
                               records.vision_body(measurement, decision, include_timings=False), t_capture)

    def _logged_vision(self, record: Record) -> None:
        t_capture = record.t_host_s if record.t_sensor_s is None else record.t_sensor_s
        if not self.logged_vision and t_capture in self._measured_captures:
            return  # measured again from its frame above
        fix = records.parse_vision(record.body)
        decision = None if fix is None else self.localiser.apply_fix(t_capture, *fix)
        self._count(decision, record.body.get("error"))
        self._copy(record, {**record.body, "decision": None if decision is None else records.decision_body(decision)})

    def _count(self, decision: VisionDecision | None, error: str | None) -> None:
        """Count a vision result: the filter's decision, or the kind of error of a result without a fix."""
        if decision is None:
            self.vision_errors.add(error)
        else:
            self.decisions[decision.reason] += 1

    def summary(self, source: Source, input_errors: int) -> str:
        """The multi-line report printed on stderr."""
        c = self.counts
        lines = [f"robotd-replay: {source.name}: {c['encoder']} encoder samples "
                 f"({c['encoder_rejected']} rejected), {c['frame']} frames, {c['vision']} logged vision, "
                 f"{c['truth']} truth; {input_errors} bad input records skipped"
                 + (f"; {source.damage_count()} damaged log ranges" if source.damage_count() else "")]
        measured = sum(self.decisions.values())
        failed = self.vision_errors.total()
        lines.append(f"vision: {measured} measurements to the filter, {failed} without a fix"
                     + (f" ({self.vision_errors.describe()})" if failed else ""))
        accepted = self.decisions.get("accepted", 0)
        rejected = {k: v for k, v in self.decisions.items() if k != "accepted"}
        lines.append(f"filter: {accepted} vision updates accepted, {sum(rejected.values())} rejected"
                     + (f" ({', '.join(f'{k}: {v}' for k, v in sorted(rejected.items()))})" if rejected else ""))
        counters = self.localiser.estimator.counters
        if counters:
            lines.append("estimator counters: " + ", ".join(f"{k}={v}" for k, v in sorted(counters.items())))
        state = self.localiser.estimator.estimate.state
        true = truth_params(source.header) or {}
        lines.append("final parameters: " + ", ".join(
            f"{name}={state[3 + i]:.4f}" + (f" (true {float(true[name]):.4f})" if name in true else "")
            for i, name in enumerate(("k_r", "k_l", "k_b"))))
        if self.truth_t and self._est_t:
            lines += self._truth_lines()
        return "\n".join(lines)

    def _truth_lines(self) -> list[str]:
        """The summary's table of fused and odometry-only errors against the truth."""
        errors = {label: pose_errors(np.concatenate(self._est_t), np.concatenate(poses), np.asarray(self.truth_t),
                                     np.asarray(self.truth))
                  for label, poses in (("fused", self._est_fused), ("odometry only", self._est_odom))}
        if not errors["fused"].t_s.size:
            return [f"errors vs truth: none of the {len(self.truth_t)} truth samples is inside the estimates' time span"]
        lines = [f"errors vs truth ({len(self.truth_t)} truth samples):{'rms':>10}{'max':>10}"]
        for label, pose_error in errors.items():
            stats = pose_error.summary()
            for i, (name, unit) in enumerate((("lateral", "m"), ("yaw", "deg"), ("x", "m"), ("xy", "m"))):
                key = f"{name}_{unit}"
                head = f"  {label:<14}" if i == 0 else " " * 16
                lines.append(f"{head}{name + ' [' + unit + ']':<14}{stats['rms_' + key]:>10.4f}"
                             f"{stats['max_' + key]:>10.4f}")
        return lines


# --- command line --------------------------------------------------------------------------------

def resolve_config(args: argparse.Namespace, source: Source) -> RobotConfig:
    """The config from ``--config``, else from the input's header; CliError naming the key if bad."""
    try:
        if args.config is not None:
            return load_config(regular_input(args.config, "config"))
        if source.header is not None and isinstance(source.header.get("config"), dict):
            return config_from_dict(source.header["config"], source=f"{source.name} header",
                                    base_dir=source.base_dir)
    except ConfigError as exc:
        raise CliError(str(exc)) from None
    raise CliError(f"{source.name}: no config in its header (missing or damaged); pass --config ROBOT.yaml")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    parser.add_argument("input", type=Path, help="robotd log, or JSON Lines file (.jsonl)")
    parser.add_argument("--config", type=Path, help="robot config YAML (default: the input's header)")
    parser.add_argument("--csv", type=Path, help="write one row per estimate here")
    parser.add_argument("-o", "--output", type=Path, help="write a robotd log of inputs + results here")
    parser.add_argument("--logged-vision", action="store_true",
                        help="use the log's recorded vision results instead of measuring its frames")
    return parser.parse_args(argv)


def replay_records(source: Source, replay: Replay) -> int:
    """Feed every record of ``source`` to ``replay``; returns the number of bad records (each
    reported on stderr, up to :data:`MAX_ERRORS_SHOWN`, with where it is)."""
    errors = 0
    progress = Progress(source.size_bytes, "replaying")
    try:
        for item in source.records:
            if type(item) is EncoderBlock:      # intact encoder records, checked by the reader
                progress.update(int(item.offset[-1]))
                replay.feed_encoders(item)
                continue
            if isinstance(item, Record):
                progress.update(item.offset)
                try:
                    replay.feed(item)
                    continue
                except RecordError as exc:
                    item = RecordError(f"{source.where(item)}: {exc}")
            errors += 1
            if errors <= MAX_ERRORS_SHOWN:
                progress.close()
                print(f"{PROG}: {item} (skipped)", file=sys.stderr)
            elif errors == MAX_ERRORS_SHOWN + 1:
                print(f"{PROG}: further bad records are counted, not shown", file=sys.stderr)
        replay.finish()
    finally:
        progress.close()
    return errors


def run(args: argparse.Namespace) -> None:
    """Replay one input as the command line asks; CliError when it cannot start."""
    regular_input(args.input)
    overlap = refuse_overlap({"the input": args.input, "the config": args.config},
                             {"the --csv output": args.csv, "the -o output": args.output})
    source = open_jsonl(args.input) if args.input.suffix == ".jsonl" else open_native(args.input)
    config = resolve_config(args, source)
    calibration = Path(config.camera.calibration.name)     # the file it was read from, if any
    if calibration.is_file():
        overlap.check_input(calibration, "the camera calibration the config names")
    with contextlib.ExitStack() as outputs:
        csv_out = outputs.enter_context(open_output(args.csv)) if args.csv else None
        log_out = None
        if args.output:
            metadata = {"source": PROG, "input": args.input.name}
            if (params := truth_params(source.header)) is not None:
                metadata["truth_params"] = params
            log_out = outputs.enter_context(LogWriter(outputs.enter_context(output_path(args.output)),
                                                      config.to_dict(), robotd.__version__, metadata=metadata,
                                                      flush_each_record=False))
        replay = Replay(config, csv_out, log_out, args.logged_vision, overlap)
        errors = replay_records(source, replay)
        if log_out is not None:
            log_out.close()     # flushed and closed before the file is renamed
        print(replay.summary(source, errors), file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``robotd-replay``; returns the exit status (see :mod:`robotd.tools.cli`)."""
    return run_main(PROG, lambda: run(parse_args(argv)))


if __name__ == "__main__":
    sys.exit(main())
