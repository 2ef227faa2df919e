"""What every robotd command-line tool shares: one error path, exit statuses, safe outputs, progress.

A tool's ``main(argv)`` is ``run_main(PROG, lambda: run(parse_args(argv)))``; everything it
refuses it raises as :class:`CliError` (or any :class:`robotd.errors.RobotdError`), and
:func:`run_main` turns that into one line on standard error, ``PROG: message``, and the exit status:

======  ============================================================================================
status  meaning
======  ============================================================================================
0       done (also when bad input records were skipped and counted: the summary says how many)
1       failed while running: an output could not be written (disk full, ``-o /dev/full``)
2       cannot start: a bad flag or flag value, an output that is also an input, a file named on
        the command line that is missing or is not what it should be (not a log, bad config)
3       an optional extra (matplotlib, mcap) is not installed
130     interrupted (Ctrl-C)
======  ============================================================================================

A closed standard output (``robotd-vision ... | head -1``) ends the tool quietly with status 0, as
Unix filters do. No traceback is shown for anything robotd refuses; an unexpected exception (a
bug) is one line too, with the traceback when ``ROBOTD_TRACEBACK=1`` is set.

Every output file is written through :func:`output_path` / :func:`open_output`: into a temporary
file beside it, renamed over the final name only when complete, so a crash, a full disk or a
refused input never leaves a half-written file under the final name (and never one beside it).
:func:`refuse_overlap` refuses an output that is also an input, or two outputs that are one file.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import stat
import sys
import traceback
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import IO, NoReturn

from robotd.errors import RobotdError, close_match

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_MISSING_EXTRA = 3
EXIT_INTERRUPTED = 130


class CliError(RobotdError):
    """Why a tool stops: reported as ``PROG: message`` on one line; ``status`` is the exit status."""

    def __init__(self, message: str, status: int = EXIT_USAGE) -> None:
        super().__init__(message)
        self.status = status


class ArgumentParser(argparse.ArgumentParser):
    """argparse, with a bad flag reported through :class:`CliError` as one line (argparse's
    default prints the usage block first); its sub-parsers inherit this."""

    def error(self, message: str) -> NoReturn:
        raise CliError(f"{message} (see {self.prog} --help)")


def finite_float(text: str) -> float:
    """argparse ``type`` for a flag that takes a finite number (``nan``, ``inf`` are refused)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def did_you_mean(word: str, choices: Iterable[str]) -> str:
    """`` (did you mean 'encoder'?)`` for a misspelt name, or an empty string."""
    close = close_match(word, choices)
    return f" (did you mean '{close}'?)" if close else ""


def _quiet_stdout() -> None:
    """Point standard output at /dev/null, so the interpreter's final flush into a closed pipe
    does not print 'Exception ignored ... BrokenPipeError'."""
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


def run_main(prog: str, body: Callable[[], int | None]) -> int:
    """Run a tool's body with the one error path of the command-line tools; returns the exit status.

    Parameters
    ----------
    prog : str
        The command's name, the first word of every message.
    body : callable
        Parses the arguments and runs; returns None or an exit status.
    """
    try:
        status = body() or EXIT_OK
        sys.stdout.flush()      # a full disk or a closed pipe behind stdout surfaces here, not at exit
        return status
    except CliError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return exc.status
    except RobotdError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        _quiet_stdout()
        return EXIT_OK
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except OSError as exc:
        where = exc.filename if exc.filename is not None else "standard output"
        print(f"{prog}: {where}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_FAILURE
    except Exception as exc:  # a bug: still one line, unless asked for the traceback
        if os.environ.get("ROBOTD_TRACEBACK"):
            traceback.print_exc()
        print(f"{prog}: internal error: {type(exc).__name__}: {exc} "
              f"(set ROBOTD_TRACEBACK=1 to see where; please report it)", file=sys.stderr)
        return EXIT_FAILURE


# --- inputs --------------------------------------------------------------------------------------

def regular_input(path: Path, what: str = "input") -> Path:
    """``path`` if it names an existing regular file; :class:`CliError` otherwise.

    A FIFO, a device (``/dev/null``) or a directory is refused before it is opened, so a reader
    never blocks on a FIFO without a writer.
    """
    try:
        mode = os.stat(path).st_mode
    except OSError as exc:
        raise CliError(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(mode):
        kind = "a directory" if stat.S_ISDIR(mode) else "not a regular file"
        raise CliError(f"{path}: {kind}; {what} must be a regular file")
    return path


# --- outputs -------------------------------------------------------------------------------------

def _identity(path: Path) -> tuple[str, tuple[int, int] | None]:
    """(resolved path, (device, inode) when the file exists) of a path."""
    resolved = os.path.realpath(path)
    try:
        info = os.stat(resolved)
    except OSError:
        return resolved, None
    return resolved, (info.st_dev, info.st_ino)


class Overlap:
    """The files a run reads and writes, to refuse an output that is an input or another output.

    Files are compared by resolved path and, for those that exist, by device and inode (so a hard
    link or another spelling of the same file is caught too).
    """

    def __init__(self) -> None:
        self._paths: dict[str, str] = {}
        self._inodes: dict[tuple[int, int], str] = {}
        self._outputs: set[str] = set()
        self._output_inodes: set[tuple[int, int]] = set()

    def _clash(self, path: Path) -> tuple[str, str | None]:
        resolved, inode = _identity(path)
        return resolved, self._paths.get(resolved) or (self._inodes.get(inode) if inode else None)

    def _add(self, path: Path, role: str) -> None:
        resolved, inode = _identity(path)
        self._paths.setdefault(resolved, role)
        if inode is not None:
            self._inodes.setdefault(inode, role)

    def add_input(self, path: Path | None, role: str) -> None:
        """Record an input (``role`` names it in messages, e.g. ``"the input log"``)."""
        if path is not None:
            self._add(path, role)

    def add_output(self, path: Path | None, role: str) -> None:
        """Record an output; :class:`CliError` if it is a file already recorded."""
        if path is None:
            return
        if os.path.realpath(path) == os.path.realpath(os.devnull):
            return      # writing several outputs to /dev/null discards them all, as asked
        if os.path.isdir(path):
            raise CliError(f"{path}: is a directory; {role} must be a file")
        _, clash = self._clash(path)
        if clash is not None:
            raise CliError(f"{path}: {role} is the same file as {clash}; refusing to overwrite it")
        self._add(path, role)
        resolved, inode = _identity(path)
        self._outputs.add(resolved)
        if inode is not None:
            self._output_inodes.add(inode)

    def check_input(self, path: Path, role: str) -> None:
        """:class:`CliError` if an input met during the run (a frame file) is one of the outputs."""
        resolved, inode = _identity(path)
        if resolved in self._outputs or (inode is not None and inode in self._output_inodes):
            raise CliError(f"{path}: {role} is also an output of this run; refusing to overwrite it")


def refuse_overlap(inputs: Mapping[str, Path | None], outputs: Mapping[str, Path | None]) -> Overlap:
    """Refuse (:class:`CliError`) an output that is one of the inputs or another output.

    Parameters
    ----------
    inputs, outputs : mapping of role -> path or None
        Roles name the files in the message, e.g. ``{"the input log": Path("run.log")}``.
    """
    overlap = Overlap()
    for role, path in inputs.items():
        overlap.add_input(path, role)
    for role, path in outputs.items():
        overlap.add_output(path, role)
    return overlap


def write_error(path: Path | str, exc: OSError) -> CliError:
    """The one-line error, exit status 1, of an output that could not be written."""
    return CliError(f"{path}: cannot write: {exc.strerror or exc}", status=EXIT_FAILURE)


@contextlib.contextmanager
def output_path(path: Path | str) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; renamed to ``path`` when the block succeeds.

    When the block raises, the temporary file is removed and ``path`` is left as it was. A path
    that exists and is not a regular file (``/dev/null``, ``/dev/full``, a FIFO) is written
    directly. The temporary file keeps the suffix (writers that choose the format by it, such as
    OpenCV's and matplotlib's, still do) and gets the permissions a newly created file would.
    An OSError naming the temporary file (as ``open`` and :class:`robotd.logfile.LogWriter`
    raise them) becomes :class:`CliError` with exit status 1, naming ``path``.
    """
    final = Path(os.path.realpath(path))    # through a symbolic link: replace its target, keep the link
    try:
        special = not stat.S_ISREG(os.stat(final).st_mode)
    except FileNotFoundError:
        special = False
    except OSError as exc:
        raise write_error(path, exc) from None
    target = final if special else _create_temporary(final, path)
    try:
        yield target
        if not special:
            os.replace(target, final)
    except OSError as exc:
        if not special:
            _remove(target)
        if exc.filename is not None and os.fspath(exc.filename) in (str(target), str(final)):
            raise write_error(path, exc) from None
        raise
    except BaseException:
        if not special:
            _remove(target)
        raise


def _create_temporary(final: Path, shown: Path | str) -> Path:
    for attempt in range(100):
        candidate = final.with_name(f".{final.stem}.tmp{os.getpid()}-{attempt}{final.suffix}")
        try:
            # 0o666 and the umask, as open() would create the final file
            os.close(os.open(candidate, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            return candidate
        except FileExistsError:
            continue
        except OSError as exc:
            raise write_error(shown, exc) from None
    raise CliError(f"{shown}: cannot create a temporary file beside it", status=EXIT_FAILURE)


def _remove(path: Path) -> None:
    with contextlib.suppress(OSError):
        os.unlink(path)


class _NamedOutput:
    """A file whose write errors name it (``filename`` set), for :func:`output_path` to report."""

    def __init__(self, stream: IO, name: Path) -> None:
        self._stream, self._name = stream, str(name)

    def write(self, data):
        try:
            return self._stream.write(data)
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, self._name) from None

    def flush(self) -> None:
        try:
            self._stream.flush()
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, self._name) from None


@contextlib.contextmanager
def open_output(path: Path | str, text: bool = True) -> Iterator[IO]:
    """An output file opened through :func:`output_path` (``text``: UTF-8 text with ``\\n`` lines).

    Only ``write`` and ``flush`` are offered; the file is closed (and renamed) when the block ends.
    """
    with output_path(path) as target:
        stream = open(target, "w", encoding="utf-8", newline="") if text else open(target, "wb")
        named = _NamedOutput(stream, target)
        try:
            yield named  # type: ignore[misc]
            named.flush()
        finally:
            try:
                stream.close()      # flushes: an error here (full disk) must name the file too
            except OSError as exc:
                raise OSError(exc.errno, exc.strerror, str(target)) from None


def write_bytes(path: Path | str, data: bytes) -> None:
    """Write a whole file (an image) through :func:`output_path`."""
    with open_output(path, text=False) as stream:
        stream.write(data)


# --- summaries -----------------------------------------------------------------------------------

class ErrorKinds:
    """Error messages counted by kind, for a summary line.

    The kind is a message's head (the text before its first colon) with its numbers and
    parenthesised details replaced by ``#``, so that "image is 320x240 but ..." and "image is
    160x120 but ..." count together; the summary shows the first distinct heads of each kind with
    their numbers, not the ``#`` template (a reader needs the figures to act on).

    Parameters
    ----------
    examples : int
        Distinct heads kept per kind.
    whole : bool
        Take the whole message as its head (for reports that list each kind on a line of its own).
    """

    def __init__(self, examples: int = 2, whole: bool = False) -> None:
        self.counts: Counter[str] = Counter()
        self._heads: dict[str, list[str]] = {}
        self._examples = examples
        self._whole = whole

    def head(self, message: str | None) -> str:
        """A message's text before its first colon, whitespace collapsed ("not ok" for none)."""
        text = str(message or "not ok")
        return re.sub(r"\s+", " ", text if self._whole else text.split(":")[0]).strip()

    def kind(self, message: str | None) -> str:
        """The kind of a message: its head with numbers and parenthesised details as ``#``."""
        return re.sub(r"\s+", " ", re.sub(r"\([^)]*\)|[-+]?\d+(\.\d+)?", "#", self.head(message))).strip()

    def add(self, message: str | None) -> None:
        """Count one message."""
        kind = self.kind(message)
        self.counts[kind] += 1
        heads = self._heads.setdefault(kind, [])
        head = self.head(message)
        if head not in heads and len(heads) <= self._examples:
            heads.append(head)

    def total(self) -> int:
        """Messages counted."""
        return sum(self.counts.values())

    def items(self) -> list[tuple[str, int]]:
        """(shown text, count) per kind, in the order of the kinds' templates: the first heads of the
        kind, with ", ..." when there were more."""
        shown = []
        for kind in sorted(self.counts):
            heads = self._heads[kind]
            text = " / ".join(heads[:self._examples]) + (" / ..." if len(heads) > self._examples else "")
            shown.append((text, self.counts[kind]))
        return shown

    def describe(self) -> str:
        """``"text: count, text: count"`` for a summary line."""
        return ", ".join(f"{text}: {count}" for text, count in self.items())


# --- progress ------------------------------------------------------------------------------------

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
