"""robotd-dump: look into a robotd log (info), export parts of it (CSV, JSON Lines), plot it, or
convert it to MCAP for Foxglove.

    robotd-dump LOG info
    robotd-dump LOG export --topics pose --format csv -o pose.csv [--start-s T] [--end-s T]
    robotd-dump LOG export --topics encoder,truth --format jsonl -o run.jsonl [--frames-dir DIR]
    robotd-dump LOG plot -o run.png
    robotd-dump LOG mcap -o run.mcap

Damaged byte ranges are skipped by the reader and reported; a record whose body is malformed for
the command (a mistyped pose, an undecodable frame) is skipped, counted and reported too, and the
rest is written. Outputs are written to a temporary file renamed when complete; an output that is
the log (or another output) is refused. Exit status (``robotd.tools.cli``): 0 on success (also when
damage or malformed records were skipped), 2 on bad arguments or an unreadable log, 1 when an
output cannot be written, 3 when an optional extra (matplotlib, mcap) is missing.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from robotd.logfile import LogFormatError, LogReader, Record
from robotd.records import TOPICS, RecordError, decode_frame, json_safe
from robotd.tools.cli import (
    ArgumentParser,
    CliError,
    Overlap,
    Progress,
    did_you_mean,
    finite_float,
    open_output,
    output_path,
    refuse_overlap,
    run_main,
    write_bytes,
    write_error,
)

PROG = "robotd-dump"
GAP_FACTOR = 5.0
"""An interval between two records of a topic counts as a gap when it exceeds this many median
intervals of that topic (a camera at 30 fps that misses 4 frames in a row is reported)."""
MAX_SKIPPED_SHOWN = 10
"""Malformed records named on stderr before the rest are only counted."""


class Skipped:
    """Malformed records left out of an output: the first few named on stderr, all counted."""

    def __init__(self) -> None:
        self.count = 0

    def add(self, record: Record, reason: object) -> None:
        self.count += 1
        if self.count <= MAX_SKIPPED_SHOWN:
            print(f"{PROG}: record seq {record.seq} at offset {record.offset}: {reason} (skipped)", file=sys.stderr)

    def report(self) -> None:
        if self.count:
            print(f"{PROG}: {self.count} malformed records skipped", file=sys.stderr)


def iterate_with_progress(log: LogReader, label: str, topics: Iterable[str] | None = None) -> Iterator[Record]:
    """The log's records, with a progress bar over the file's bytes."""
    progress = Progress(log.size_bytes, label)
    try:
        for record in log.records(topics):
            progress.update(record.offset)
            yield record
    finally:
        progress.close()


def open_log(path: str) -> LogReader:
    """Open a log or raise :class:`CliError` naming the file."""
    try:
        return LogReader(path)
    except LogFormatError as exc:
        raise CliError(str(exc)) from None


# --- info ----------------------------------------------------------------------------------------

def describe(log: LogReader, out: IO[str]) -> None:
    """Print topics, counts, rates, time span, gaps, sequence holes and damaged ranges."""
    times: dict[str, list[float]] = defaultdict(list)
    seqs: list[int] = []
    for record in iterate_with_progress(log, "reading"):
        times[record.topic].append(record.t_host_s)
        seqs.append(record.seq)
    header = log.header
    out.write(f"log: {log.path} ({log.size_bytes} bytes)\n")
    if header is None:
        out.write("header: DAMAGED (format, versions and config unknown)\n")
    else:
        extra = sorted(k for k in header if k not in ("format", "schema_version", "software_version", "config"))
        out.write(f"header: {header['format']} schema {header.get('schema_version')}, written by robotd "
                  f"{header.get('software_version')}; config sections: "
                  f"{', '.join(sorted(header.get('config') or {})) or '(none)'}"
                  + (f"; metadata: {', '.join(extra)}" if extra else "") + "\n")
    every = [t for ts in times.values() for t in ts]
    if every:
        first, last = min(every), max(every)
        out.write(f"records: {len(every)}, host time {first:.6f} .. {last:.6f} s (span {last - first:.3f} s)\n")
    else:
        out.write("records: 0\n")
    out.write(f"{'topic':<10}{'count':>9}{'rate_hz':>11}{'first_s':>15}{'last_s':>15}{'max_gap_s':>11}{'gaps':>6}\n")
    gap_lines = []
    for topic in sorted(times):
        t = np.asarray(times[topic])
        intervals = np.diff(t)
        rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else float("nan")
        max_gap = float(intervals.max()) if intervals.size else float("nan")
        gaps = (np.flatnonzero(intervals > GAP_FACTOR * np.median(intervals)) if intervals.size > 1
                else np.zeros(0, dtype=np.int64))
        out.write(f"{topic:<10}{len(t):>9}{rate:>11.2f}{t[0]:>15.6f}{t[-1]:>15.6f}{max_gap:>11.4f}{len(gaps):>6}\n")
        for i in list(gaps)[:5]:
            gap_lines.append(f"  {topic}: {intervals[i]:.4f} s without a record after t={t[i]:.6f} s\n")
        if len(gaps) > 5:
            gap_lines.append(f"  {topic}: ... and {len(gaps) - 5} more gaps\n")
    if gap_lines:
        out.write(f"gaps (longer than {GAP_FACTOR:g}x the topic's median interval):\n" + "".join(gap_lines))
    holes = sequence_holes(seqs)
    if holes:
        lost = sum(b - a + 1 for a, b in holes)
        shown = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in holes[:10])
        out.write(f"missing sequence numbers: {lost} records lost ({shown}{', ...' if len(holes) > 10 else ''})\n")
    damage = log.damage
    if damage:
        out.write(f"damaged ranges: {len(damage)} ({sum(d.length for d in damage)} bytes)\n")
        for d in damage:
            out.write(f"  offset {d.offset} length {d.length}: {d.reason}\n")
    else:
        out.write("damaged ranges: none\n")


def sequence_holes(seqs: list[int]) -> list[tuple[int, int]]:
    """Inclusive ranges of sequence numbers missing between the first and last one seen."""
    holes = []
    for previous, current in zip(seqs, seqs[1:]):
        if current > previous + 1:
            holes.append((previous + 1, current - 1))
    return holes


# --- export --------------------------------------------------------------------------------------

def flatten(body: dict, prefix: str = "") -> dict[str, Any]:
    """Flatten nested maps and lists into CSV columns: ``cov`` 2x2 -> ``cov_0_0`` .. ``cov_1_1``,
    ``timings_s`` -> ``timings_s.edges``; bytes are left out (they are not tabular)."""
    flat: dict[str, Any] = {}
    for key, value in body.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(flatten(value, name + "."))
        elif isinstance(value, (list, tuple)):
            if all(isinstance(v, str) for v in value):
                flat[name] = " ".join(value)
            else:
                flat.update(flatten({str(i): v for i, v in enumerate(value)}, name + "_"))
        elif not isinstance(value, (bytes, bytearray)):
            flat[name] = value
    return flat


def selected(log: LogReader, topics: set[str] | None, start_s: float | None, end_s: float | None,
             label: str) -> Iterator[Record]:
    for record in iterate_with_progress(log, label, topics):
        if (start_s is None or record.t_host_s >= start_s) and (end_s is None or record.t_host_s <= end_s):
            yield record


def _converted(records: Iterable[Record], convert: Callable[[Record], Any], skipped: Skipped) -> Iterator[Any]:
    """``convert(record)`` of each record; a malformed one (RecordError, a body nested too deeply)
    is skipped and counted instead of ending the export."""
    for record in records:
        try:
            yield convert(record)
        except (RecordError, RecursionError) as exc:
            skipped.add(record, "body nested too deeply" if isinstance(exc, RecursionError) else exc)


def export_csv(log: LogReader, topics: set[str] | None, out: IO[str], window: tuple[float | None, float | None],
               skipped: Skipped) -> int:
    """Write one topic's records as CSV (a column per flattened body entry); returns the number written."""
    if topics is None or len(topics) != 1:
        raise CliError("CSV export takes exactly one topic (e.g. --topics pose); use --format jsonl for several")
    base = ("topic", "seq", "t_host_s", "t_sensor_s")
    columns: dict[str, None] = {}
    for flat in _converted(selected(log, topics, *window, "scanning"), lambda r: flatten(r.body), Skipped()):
        columns.update(dict.fromkeys(flat))
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(base + tuple(columns))
    count = 0
    for record, flat in _converted(selected(log, topics, *window, "exporting"), lambda r: (r, flatten(r.body)),
                                   skipped):
        writer.writerow([record.topic, record.seq, repr(record.t_host_s),
                         "" if record.t_sensor_s is None else repr(record.t_sensor_s)]
                        + [_csv_cell(flat.get(c)) for c in columns])
        count += 1
    return count


def export_jsonl(log: LogReader, topics: set[str] | None, out: IO[str], window: tuple[float | None, float | None],
                 frames: FrameWriter | None, skipped: Skipped) -> int:
    """Write the chosen records as JSON Lines (frames as PNG files when ``frames`` is given)."""
    def line(record: Record) -> str:
        body = dict(record.body)
        if record.topic == "frame" and frames is not None:
            body.pop("data", None)
            body["path"] = frames.write(record)
        item = {"topic": record.topic, "seq": record.seq, "t_host_s": record.t_host_s,
                "t_sensor_s": record.t_sensor_s, "body": json_safe(body)}
        return json.dumps(item, allow_nan=False) + "\n"

    count = 0
    for text in _converted(selected(log, topics, *window, "exporting"), line, skipped):
        out.write(text)
        count += 1
    return count


def _csv_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


class FrameWriter:
    """Saves frame records as PNG files in a directory, named by sequence number.

    Parameters
    ----------
    frames_dir : Path
        Where the PNG files go (created when the first frame is written).
    out_dir : Path
        The JSON Lines file's directory: the paths written are relative to it where possible.
    overlap : Overlap
        The run's inputs and outputs; a frame file that is one of them is refused.
    """

    def __init__(self, frames_dir: Path, out_dir: Path, overlap: Overlap) -> None:
        self.frames_dir, self.out_dir, self.overlap = frames_dir, out_dir, overlap
        if frames_dir.exists() and not frames_dir.is_dir():
            raise CliError(f"--frames-dir {frames_dir}: exists and is not a directory")

    def write(self, record: Record) -> str:
        """Save a frame record's image as PNG; returns its path relative to ``out_dir`` (POSIX form).

        Raises
        ------
        RecordError
            If the record's image cannot be decoded (the caller skips the record).
        """
        import cv2

        image = decode_frame(record.body)
        path = self.frames_dir / f"frame_{record.seq:08d}.png"
        self.overlap.add_output(path, "a frame file")
        ok, png = cv2.imencode(".png", image)
        if not ok:
            raise RecordError("cannot encode its image as PNG")
        try:
            self.frames_dir.mkdir(parents=True, exist_ok=True)      # on the first frame: no empty directory
        except OSError as exc:
            raise write_error(self.frames_dir, exc) from None
        write_bytes(path, png.tobytes())
        try:
            return path.resolve().relative_to(self.out_dir.resolve()).as_posix()
        except ValueError:
            return str(path.resolve())


# --- command line --------------------------------------------------------------------------------

def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    parser.add_argument("log", type=Path, help="robotd log file")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sub.add_parser("info", help="topics, counts, rates, time span, gaps, damaged ranges")
    exp = sub.add_parser("export", help="chosen topics and a time window to CSV or JSON Lines")
    exp.add_argument("--topics", help="comma-separated topics (default: all; CSV: exactly one)")
    exp.add_argument("--format", choices=("csv", "jsonl"), default="jsonl")
    exp.add_argument("--start-s", type=finite_float, help="first host time to export, seconds (as info shows)")
    exp.add_argument("--end-s", type=finite_float, help="last host time to export, seconds")
    exp.add_argument("--frames-dir", type=Path, help="JSON Lines: save frames here as PNG and refer to them")
    exp.add_argument("-o", "--output", type=Path, help="output file (default: stdout)")
    plot = sub.add_parser("plot", help="trajectory, lateral and yaw error, parameters -> PNG (needs matplotlib)")
    plot.add_argument("-o", "--output", type=Path, help="PNG file (default: LOG with .png)")
    mc = sub.add_parser("mcap", help="convert to MCAP with JSON-schema channels for Foxglove (needs mcap)")
    mc.add_argument("-o", "--output", type=Path, help="MCAP file (default: LOG with .mcap)")
    args = parser.parse_args(argv)
    if args.command == "export" and None not in (args.start_s, args.end_s) and args.start_s > args.end_s:
        raise CliError(f"--start-s {args.start_s:g} is after --end-s {args.end_s:g}: nothing to export")
    return args


def chosen_topics(text: str | None, log: LogReader) -> set[str] | None:
    """The ``--topics`` set; a name that is neither a robotd topic nor in the log is a usage error
    (with the nearest name), so that a typo does not silently export nothing."""
    if not text:
        return None
    topics = {t.strip() for t in text.split(",") if t.strip()}
    if not topics:
        raise CliError(f"--topics {text!r} names no topic")
    if not topics <= set(TOPICS):     # a custom topic is fine if the log holds it
        known = set(TOPICS) | {record.topic for record in iterate_with_progress(log, "scanning")}
        for name in sorted(topics - known):
            raise CliError(f"--topics: no topic '{name}' in robotd logs or in {log.path}"
                           f"{did_you_mean(name, known)}; topics: {', '.join(sorted(known))}")
    return topics


def run_export(args: argparse.Namespace, log: LogReader) -> None:
    overlap = refuse_overlap({"the log": args.log}, {"the -o output": args.output})
    topics = chosen_topics(args.topics, log)
    if args.format == "csv" and (topics is None or len(topics) != 1):
        raise CliError("CSV export takes exactly one topic (e.g. --topics pose); use --format jsonl for several")
    frames = None
    if args.frames_dir is not None and args.format == "jsonl":
        frames = FrameWriter(args.frames_dir, args.output.parent if args.output else Path.cwd(), overlap)
    skipped = Skipped()
    window = (args.start_s, args.end_s)
    with open_output(args.output) if args.output else _stdout() as out:
        if args.format == "csv":
            count = export_csv(log, topics, out, window, skipped)
        else:
            count = export_jsonl(log, topics, out, window, frames, skipped)
    skipped.report()
    print(f"{PROG}: exported {count} records", file=sys.stderr)


class _stdout:
    """Standard output as an export target (left open)."""

    def __enter__(self) -> IO[str]:
        return sys.stdout

    def __exit__(self, *exc_info: object) -> None:
        return None


def run_plot(args: argparse.Namespace, log: LogReader) -> None:
    from robotd.tools.dump_plot import plot_log

    output = args.output or args.log.with_suffix(".png")
    refuse_overlap({"the log": args.log}, {"the plot": output})
    try:
        with output_path(output) as target:
            try:
                traj = plot_log(log, target, iterate_with_progress(log, "reading"))
            except OSError as exc:      # matplotlib's write errors carry no file name
                raise write_error(output, exc) from None
    except ValueError as exc:  # a log without poses
        raise CliError(str(exc)) from None
    for reason in traj.skipped[:MAX_SKIPPED_SHOWN]:
        print(f"{PROG}: {reason} (skipped)", file=sys.stderr)
    if traj.skipped:
        print(f"{PROG}: {len(traj.skipped)} malformed records skipped", file=sys.stderr)
    print(f"{PROG}: wrote {output}", file=sys.stderr)


def run_mcap(args: argparse.Namespace, log: LogReader) -> None:
    from robotd.tools.dump_mcap import write_mcap

    output = args.output or args.log.with_suffix(".mcap")
    refuse_overlap({"the log": args.log}, {"the MCAP output": output})
    skipped = Skipped()
    try:
        with output_path(output) as target:
            try:
                # write_mcap checks each record against its channel's schema; a bad one is skipped here
                count = write_mcap(log, target, iterate_with_progress(log, "converting"), on_bad=skipped.add)
            except OSError as exc:
                raise write_error(output, exc) from None
    except (TypeError, ValueError) as exc:  # a body the checks above let through
        raise CliError(f"{args.log}: cannot convert a record to MCAP: {exc}") from None
    skipped.report()
    print(f"{PROG}: wrote {count} messages to {output}", file=sys.stderr)


def run(args: argparse.Namespace) -> None:
    log = open_log(args.log)
    with log:
        if args.command == "info":
            describe(log, sys.stdout)
        else:
            {"export": run_export, "plot": run_plot, "mcap": run_mcap}[args.command](args, log)
        if log.damage and args.command != "info":
            print(f"{PROG}: {args.log}: {len(log.damage)} damaged ranges skipped "
                  f"(see robotd-dump {args.log} info)", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``robotd-dump``; returns the exit status (see :mod:`robotd.tools.cli`)."""
    return run_main(PROG, lambda: run(parse_args(argv)))


if __name__ == "__main__":
    sys.exit(main())
