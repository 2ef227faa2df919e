"""Frames from files: an image sequence or a video, each frame with its exposure time.

Layouts
-------
Image sequence: a directory of ``.png`` / ``.jpg`` / ``.jpeg`` / ``.pgm`` / ``.bmp`` images plus the
exposure times in ``times.csv`` or ``times.json`` in the same directory:

- ``times.csv`` with a header: either ``file,t_capture_s`` (one row per image, any order; the rows
  define the sequence, sorted by time) or ``t_capture_s`` alone (one row per image in file-name order);
- ``times.json``: a list of numbers (file-name order), a list of ``{"file": ..., "t_capture_s": ...}``
  objects, or an object mapping file name to time.

Video: any file OpenCV's FFmpeg backend reads. Times come from ``VIDEO.times.csv`` /
``VIDEO.times.json`` beside it (the ``t_capture_s`` column or a list, one per frame), or else from the
container's presentation time of each frame (``CAP_PROP_POS_MSEC``).

Times are seconds and must be finite and strictly increasing. :class:`FileSource` yields them as
recorded (for replays and tests); :class:`PacedFileReader` plays a source in real time as a live
camera, re-stamped onto the host monotonic clock.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Generator, Iterator
from pathlib import Path

import cv2
import numpy as np

from robotd.drivers.samples import Frame
from robotd.errors import RobotdError
from robotd.vision.pipeline import to_grey
from robotd.yamlfile import YamlFileError, read_text

from .capture import BadFrame, CameraError, RawFrame
from .image_codec import ImageError, check_size, read_image_file

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pgm", ".bmp")
# A times file of a day of video at 30 fps is ~50 MB of CSV; larger is not a times file.
_MAX_TIMES_BYTES = 64 << 20


class FileSourceError(RobotdError, ValueError):
    """A file source that cannot be used; the message names the file (and row or key)."""


def _read_text(path: Path) -> str:
    """The file's UTF-8 text, bounded: a one-line error for a binary or non-UTF-8 file, a FIFO
    or an endless device, instead of a UnicodeDecodeError or a hang (robotd.yamlfile.read_text)."""
    try:
        return read_text(path, "times file", _MAX_TIMES_BYTES)
    except YamlFileError as exc:
        raise FileSourceError(str(exc)) from None


def _read_times_csv(path: Path) -> tuple[list[str] | None, list[float]]:
    rows = list(csv.reader(io.StringIO(_read_text(path), newline="")))
    if not rows:
        raise FileSourceError(f"{path}: empty; expected a header 'file,t_capture_s' or 't_capture_s'")
    header = [cell.strip() for cell in rows[0]]
    if "t_capture_s" not in header:
        raise FileSourceError(f"{path}: header {header} has no 't_capture_s' column")
    t_col = header.index("t_capture_s")
    f_col = header.index("file") if "file" in header else None
    files: list[str] = []
    times: list[float] = []
    for line_no, row in enumerate(rows[1:], start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        try:
            times.append(float(row[t_col]))
            if f_col is not None:
                files.append(row[f_col].strip())
        except (IndexError, ValueError):
            raise FileSourceError(f"{path}: line {line_no}: expected a number in column "
                                  f"'t_capture_s', got {row}") from None
    return (files if f_col is not None else None), times


def _read_times_json(path: Path) -> tuple[list[str] | None, list[float]]:
    text = _read_text(path)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FileSourceError(f"{path}: not valid JSON (line {exc.lineno})") from None
    except RecursionError:
        raise FileSourceError(f"{path}: nested too deeply to be a times file") from None
    try:
        if isinstance(data, dict):
            return list(data), [float(t) for t in data.values()]
        if isinstance(data, list) and all(isinstance(item, dict) for item in data) and data:
            return [str(item["file"]) for item in data], [float(item["t_capture_s"]) for item in data]
        if isinstance(data, list):
            return None, [float(t) for t in data]
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise FileSourceError(f"{path}: every entry needs 'file' and a numeric 't_capture_s' "
                              f"({exc!r})") from None
    raise FileSourceError(f"{path}: expected a list of times or of {{file, t_capture_s}} objects")


def read_times(path: str | Path) -> tuple[list[str] | None, np.ndarray]:
    """Read a ``times.csv`` / ``times.json`` file.

    Returns
    -------
    files : list of str or None
        File names when the times file names them, else None (times are in file-name order).
    times_s : ndarray, shape (N,)
        Exposure times, seconds, as listed (checked finite).
    """
    path = Path(path)
    files, times = (_read_times_json if path.suffix == ".json" else _read_times_csv)(path)
    times_s = np.asarray(times, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(times_s))
    if bad.size:
        raise FileSourceError(f"{path}: entry {int(bad[0]) + 1}: time {times_s[bad[0]]} is not finite")
    return files, times_s


def _check_increasing(times_s: np.ndarray, where: str) -> None:
    steps = np.diff(times_s)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        i = int(bad[0])
        raise FileSourceError(f"{where}: time of frame {i + 2} ({times_s[i + 1]!r} s) is not after "
                              f"frame {i + 1} ({times_s[i]!r} s); times must strictly increase")


def _times_file(candidates: list[Path]) -> Path | None:
    return next((p for p in candidates if p.is_file()), None)


class FileSource:
    """Frames of an image directory or a video file, with their recorded exposure times.

    Parameters
    ----------
    path : str or Path
        A directory of images with ``times.csv``/``times.json``, or a video file.
    times_path : str or Path, optional
        A times file to use instead of the default location.

    Raises
    ------
    FileSourceError
        Missing path, missing or malformed times, count mismatch, unreadable video; the message
        names the file.
    """

    def __init__(self, path: str | Path, times_path: str | Path | None = None) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise FileSourceError(f"{self.path}: no such file or directory")
        self.is_video = not self.path.is_dir()
        if self.is_video:
            times_file = Path(times_path) if times_path else _times_file(
                [self.path.with_name(self.path.name + ".times.csv"),
                 self.path.with_name(self.path.name + ".times.json")])
            capture = cv2.VideoCapture(str(self.path))
            opened = capture.isOpened()
            size_px = (int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))
            capture.release()
            if not opened:
                raise FileSourceError(f"{self.path}: OpenCV cannot open it as a video")
            try:   # the container's size, before any frame is decoded
                check_size(*size_px, "video frames are")
            except ImageError as exc:
                raise FileSourceError(f"{self.path}: {exc}") from None
            self.files: list[Path] = []
            self.times_s: np.ndarray | None = None
            if times_file is not None:
                _, self.times_s = read_times(times_file)
                _check_increasing(self.times_s, str(times_file))
        else:
            times_file = Path(times_path) if times_path else _times_file(
                [self.path / "times.csv", self.path / "times.json"])
            if times_file is None:
                raise FileSourceError(f"{self.path}: no times.csv or times.json with the exposure time "
                                      f"of each image")
            names, times_s = read_times(times_file)
            if names is None:
                images = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
                if len(images) != times_s.size:
                    raise FileSourceError(f"{times_file}: {times_s.size} times for {len(images)} images "
                                          f"in {self.path}")
            else:
                images = [self.path / name for name in names]
                missing = [str(p) for p in images if not p.is_file()]
                if missing:
                    raise FileSourceError(f"{times_file}: lists {missing[0]}, which does not exist")
                order = np.argsort(times_s, kind="stable")
                images = [images[i] for i in order]
                times_s = times_s[order]
            _check_increasing(times_s, str(times_file))
            self.files = images
            self.times_s = times_s

    def __len__(self) -> int:
        if self.times_s is None:
            raise TypeError(f"{self.path}: a video without a times file has no known length")
        return int(self.times_s.size)

    def __iter__(self) -> Iterator[Frame]:
        """The frames in time order; raises :class:`FileSourceError` at the first unusable one."""
        for item in self.items():
            if isinstance(item, FileSourceError):
                raise item
            yield item

    def items(self) -> Generator[Frame | FileSourceError, None, None]:
        """Like iterating, but an image file that cannot be used (unreadable, not an image, a
        decompression bomb: see :mod:`drivers.camera.image_codec`) comes as its error, in its place,
        and the images after it still come. A video still raises."""
        return self._iter_video() if self.is_video else self._iter_images()

    def _iter_images(self) -> Generator[Frame | FileSourceError, None, None]:
        assert self.times_s is not None     # an image directory always has its times
        for seq, (path, t_s) in enumerate(zip(self.files, self.times_s)):
            try:
                image = read_image_file(path)
            except ImageError as exc:
                yield FileSourceError(f"{path}: {exc}")
                continue
            yield Frame(t_capture_s=float(t_s), image=image, seq=seq, t_received_s=float(t_s))

    def _iter_video(self) -> Generator[Frame | FileSourceError, None, None]:
        capture = cv2.VideoCapture(str(self.path))
        try:
            seq = 0
            last_t_s = -math.inf
            while capture.grab():
                pts_s = capture.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
                ok, image = capture.retrieve()
                if not ok:
                    raise FileSourceError(f"{self.path}: frame {seq + 1} cannot be decoded")
                if self.times_s is not None:
                    if seq >= self.times_s.size:
                        raise FileSourceError(f"{self.path}: more frames than the {self.times_s.size} "
                                              f"times given for it")
                    t_s = float(self.times_s[seq])
                else:
                    if pts_s <= last_t_s:
                        raise FileSourceError(f"{self.path}: frame {seq + 1} presentation time "
                                              f"{pts_s} s is not after {last_t_s} s; give a times file")
                    t_s = pts_s
                last_t_s = t_s
                grey = to_grey(image)
                if isinstance(grey, str):
                    raise FileSourceError(f"{self.path}: frame {seq + 1}: {grey}")
                yield Frame(t_capture_s=t_s, image=grey, seq=seq, t_received_s=t_s)
                seq += 1
            if self.times_s is not None and seq != self.times_s.size:
                raise FileSourceError(f"{self.path}: {seq} frames but {self.times_s.size} times")
        finally:
            capture.release()


class PacedFileReader:
    """Plays a :class:`FileSource` in real time as a live :class:`~drivers.camera.capture.FrameReader`.

    Frame ``i`` is delivered at ``t_open + (t_i - t_0)`` on the host monotonic clock and stamped with
    that time, so a recording replays at its own rate. After the last frame it delivers nothing
    (the camera then sees a stall and reopens, which plays the source again). An image that cannot
    be used is a :class:`~drivers.camera.capture.BadFrame` (counted; the next image follows).
    """

    def __init__(self, source: FileSource) -> None:
        self.name = f"files:{source.path}"
        self._frames = source.items()
        self._t_open_s = time.monotonic()
        self._t_first_s: float | None = None
        self._pending: Frame | None = None
        self._ended = False

    def read(self, timeout_s: float) -> RawFrame | None:
        if self._pending is None and not self._ended:
            try:
                item = next(self._frames)
            except StopIteration:
                self._ended = True
            except FileSourceError as exc:
                raise CameraError(str(exc)) from None
            else:
                if isinstance(item, FileSourceError):
                    raise BadFrame(str(item))
                self._pending = item
        if self._pending is None:
            time.sleep(timeout_s)
            return None
        if self._t_first_s is None:
            self._t_first_s = self._pending.t_capture_s
        due_s = self._t_open_s + (self._pending.t_capture_s - self._t_first_s)
        wait_s = due_s - time.monotonic()
        if wait_s > timeout_s:
            time.sleep(timeout_s)
            return None
        if wait_s > 0:
            time.sleep(wait_s)
        frame, self._pending = self._pending, None
        return RawFrame(t_capture_s=due_s, image=frame.image, seq=frame.seq)

    def close(self) -> None:
        self._frames.close()
