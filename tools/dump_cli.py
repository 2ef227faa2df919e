"""robotd-dump: look into a robotd log (info), export parts of it (CSV, JSON Lines), plot it, or
convert it to MCAP for Foxglove.

    robotd-dump LOG info
    robotd-dump LOG export --topics pose --format csv -o pose.csv [--start-s T] [--end-s T]
    robotd-dump LOG export --topics encoder,truth --format jsonl -o run.jsonl [--frames-dir DIR]
    robotd-dump LOG plot -o run.png
    robotd-dump LOG mcap -o run.mcap

Exit status: 0 on success (also when damage was found and reported), 2 on bad arguments or an
unreadable file, 3 when an optional extra (matplotlib, mcap) is missing.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from robotd.errors import RobotdError
from robotd.logfile import LogFormatError, LogReader, Record
from robotd.records import RecordError, decode_frame, json_safe

GAP_FACTOR = 5.0
"""An interval between two records of a topic counts as a gap when it exceeds this many median
intervals of that topic (a camera at 30 fps that misses 4 frames in a row is reported)."""


class CliError(RobotdError):
    """An error reported as one line on stderr; ``status`` is the exit status."""

    def __init__(self, message: str, status: int = 2) -> None:
        super().__init__(message)
        self.status = status


class Progress:
    """A one-line progress bar on stderr, drawn only when stderr is a terminal.

    Parameters
    ----------
    total : int
        Amount that means 100 % (e.g. the file size in bytes).
    label : str
        Text before the bar.
    """

    WIDTH = 30
    """Characters of the bar itself."""

    def __init__(self, total: int, label: str, stream: IO[str] | None = None) -> None:
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() and total > 0
        self.total, self.label, self._shown = total, label, -1

    def update(self, done: int) -> None:
        """Redraw when the shown percentage changes (cheap to call per record)."""
        if not self.enabled:
            return
        percent = min(100, 100 * done // self.total)
        if percent != self._shown:
            self._shown = percent
            filled = self.WIDTH * percent // 100
            self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (self.WIDTH - filled)}] {percent:3d}%")
            self.stream.flush()

    def close(self) -> None:
        """Erase the bar."""
        if self.enabled and self._shown >= 0:
            self.stream.write("\r" + " " * (len(self.label) + self.WIDTH + 8) + "\r")
            self.stream.flush()


def iterate_with_progress(log: LogReader, label: str, topics: set[str] | None = None) -> Iterator[Record]:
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
        gaps = np.flatnonzero(intervals > GAP_FACTOR * np.median(intervals)) if intervals.size > 1 else []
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


def export(log: LogReader, topics: set[str] | None, fmt: str, out: IO[str], start_s: float | None,
           end_s: float | None, frames_dir: Path | None, out_dir: Path) -> int:
    """Write the chosen records as CSV (one topic) or JSON Lines; returns the number written."""
    base = ("topic", "seq", "t_host_s", "t_sensor_s")
    if fmt == "csv":
        if topics is None or len(topics) != 1:
            raise CliError("CSV export takes exactly one topic (e.g. --topics pose); "
                           "use --format jsonl for several")
        columns: dict[str, None] = {}
        for record in selected(log, topics, start_s, end_s, "scanning"):
            columns.update(dict.fromkeys(flatten(record.body)))
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(base + tuple(columns))
        count = 0
        for record in selected(log, topics, start_s, end_s, "exporting"):
            flat = flatten(record.body)
            writer.writerow([record.topic, record.seq, repr(record.t_host_s),
                             "" if record.t_sensor_s is None else repr(record.t_sensor_s)]
                            + [_csv_cell(flat.get(c)) for c in columns])
            count += 1
        return count
    count = 0
    for record in selected(log, topics, start_s, end_s, "exporting"):
        body = dict(record.body)
        if record.topic == "frame" and frames_dir is not None:
            body.pop("data", None)
            body["path"] = write_frame_png(record, frames_dir, out_dir)
        line = {"topic": record.topic, "seq": record.seq, "t_host_s": record.t_host_s,
                "t_sensor_s": record.t_sensor_s, "body": json_safe(body)}
        out.write(json.dumps(line, allow_nan=False) + "\n")
        count += 1
    return count


def _csv_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def write_frame_png(record: Record, frames_dir: Path, out_dir: Path) -> str:
    """Save a frame record's image as PNG; returns its path relative to ``out_dir`` (POSIX form)."""
    import cv2

    try:
        image = decode_frame(record.body)
    except RecordError as exc:
        raise CliError(f"record seq {record.seq} at offset {record.offset}: {exc}") from None
    frames_dir.mkdir(parents=True, exist_ok=True)
    path = frames_dir / f"frame_{record.seq:08d}.png"
    if not cv2.imwrite(str(path), image):
        raise CliError(f"{path}: cannot write frame image")
    try:
        return path.resolve().relative_to(out_dir.resolve()).as_posix()
    except ValueError:
        return str(path.resolve())


# --- command line --------------------------------------------------------------------------------

def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="robotd-dump", description=__doc__.split("\n\n")[0])
    parser.add_argument("log", help="robotd log file")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sub.add_parser("info", help="topics, counts, rates, time span, gaps, damaged ranges")
    exp = sub.add_parser("export", help="chosen topics and a time window to CSV or JSON Lines")
    exp.add_argument("--topics", help="comma-separated topics (default: all; CSV: exactly one)")
    exp.add_argument("--format", choices=("csv", "jsonl"), default="jsonl")
    exp.add_argument("--start-s", type=float, help="first host time to export, seconds (as info shows)")
    exp.add_argument("--end-s", type=float, help="last host time to export, seconds")
    exp.add_argument("--frames-dir", type=Path, help="JSON Lines: save frames here as PNG and refer to them")
    exp.add_argument("-o", "--output", type=Path, help="output file (default: stdout)")
    plot = sub.add_parser("plot", help="trajectory, lateral and yaw error, parameters -> PNG (needs matplotlib)")
    plot.add_argument("-o", "--output", type=Path, help="PNG file (default: LOG with .png)")
    mc = sub.add_parser("mcap", help="convert to MCAP with JSON-schema channels for Foxglove (needs mcap)")
    mc.add_argument("-o", "--output", type=Path, help="MCAP file (default: LOG with .mcap)")
    return parser.parse_args(argv)


def run(args: argparse.Namespace) -> None:
    log = open_log(args.log)
    with log:
        if args.command == "info":
            describe(log, sys.stdout)
        elif args.command == "export":
            topics = None if not args.topics else {t.strip() for t in args.topics.split(",") if t.strip()}
            out_dir = (args.output.parent if args.output else Path.cwd())
            try:
                out = open(args.output, "w", newline="") if args.output else sys.stdout
            except OSError as exc:
                raise CliError(f"{args.output}: cannot write: {exc.strerror}") from None
            try:
                count = export(log, topics, args.format, out, args.start_s, args.end_s, args.frames_dir, out_dir)
            finally:
                if out is not sys.stdout:
                    out.close()
            print(f"robotd-dump: exported {count} records", file=sys.stderr)
        elif args.command == "plot":
            from robotd.tools.dump_plot import MissingExtra, plot_log

            output = args.output or Path(args.log).with_suffix(".png")
            try:
                plot_log(log, output)
            except MissingExtra as exc:
                raise CliError(str(exc), status=3) from None
            except ValueError as exc:  # a log without poses, or a malformed pose body
                raise CliError(str(exc)) from None
            print(f"robotd-dump: wrote {output}", file=sys.stderr)
        elif args.command == "mcap":
            from robotd.tools.dump_mcap import MissingExtra, write_mcap

            output = args.output or Path(args.log).with_suffix(".mcap")
            try:
                count = write_mcap(log, output, iterate_with_progress(log, "converting"))
            except MissingExtra as exc:
                raise CliError(str(exc), status=3) from None
            except (TypeError, ValueError) as exc:  # a body with a mistyped pose or image field
                raise CliError(f"{args.log}: cannot convert a record to MCAP: {exc}") from None
            print(f"robotd-dump: wrote {count} messages to {output}", file=sys.stderr)
        if log.damage and args.command != "info":
            print(f"robotd-dump: {args.log}: {len(log.damage)} damaged ranges skipped "
                  f"(see robotd-dump {args.log} info)", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``robotd-dump``; returns the exit status."""
    args = parse_args(argv)
    try:
        run(args)
    except CliError as exc:
        print(f"robotd-dump: {exc}", file=sys.stderr)
        return exc.status
    except BrokenPipeError:  # e.g. `robotd-dump LOG export | head`
        return 0
    except KeyboardInterrupt:
        return 130
    except OSError as exc:
        print(f"robotd-dump: {exc.filename or args.log}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
