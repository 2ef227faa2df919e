"""The daemon's recorder: every input and output in the robotd log format, off the event loop.

The event loop only appends ``(topic, t_host_s, body, t_sensor_s)`` to a queue (:meth:`Recorder.
record`: no packing, no encoding, no system call); a thread of its own packs the records, encodes
frames, and flushes the log file every ``log.flush_interval_s`` (<= 1 s), so a SIGKILL loses at
most the last interval. Records reach the file in the order they were queued, which is the order
the Estimator consumed its inputs (the app queues each input as it feeds it).

Files are ``DIRECTORY/robotd-YYYYmmdd-HHMMSS-NNN.log`` (UTC start time, part number); a file that
reaches ``log.max_file_bytes`` is closed and the next part opened with the next record, and only
the newest ``log.keep_files`` are kept. When the directory is unwritable or the disk is full, recording
stops: ``on_error`` is called once with the reason (the app publishes it as an event and shows it
in status) and the robot keeps localising.
"""

from __future__ import annotations

import collections
import logging
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import robotd
from robotd import records
from robotd.config import LogSection
from robotd.logfile import LogWriter
from robotd.metrics import lower_thread_priority

log = logging.getLogger(__name__)

MAX_QUEUED_RECORDS = 200_000
"""Records waiting for the thread beyond which new ones are dropped (and counted): about 20 s of
everything at 200 Hz encoders, far more than a healthy disk ever lets pile up."""

RECORDER_NICENESS = 5
"""The recorder's thread runs nicer than the loop (but before vision: its queue must not grow)."""

_FILE_PATTERN = "robotd-*.log"


class _Frame:
    """A frame to encode on the recorder's thread (JPEG takes milliseconds: not on the loop)."""

    __slots__ = ("image", "seq")

    def __init__(self, image: np.ndarray, seq: int) -> None:
        self.image, self.seq = image, seq


class Recorder:
    """Writes queued records to rotating log files from its own thread.

    Parameters
    ----------
    section : LogSection
        Directory, rotation, retention, frame encoding, flush interval.
    config : dict
        The effective configuration, stored in each file's header (``RobotConfig.to_dict()``).
    on_error : callable (str) -> None
        Called once, from the recorder's thread, when recording stops for good (the reason).
    metadata : dict, optional
        Further header entries.
    """

    def __init__(self, section: LogSection, config: dict, on_error: Callable[[str], None],
                 metadata: dict | None = None) -> None:
        if section.directory is None:
            raise ValueError("Recorder needs log.directory")
        self.section = section
        self.directory = Path(section.directory)
        self._config = config
        self._metadata = dict(metadata or {})
        self._on_error = on_error
        self._queue: collections.deque[tuple[str, float, Any, float | None]] = collections.deque()
        self._wake = threading.Event()
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self._writer: LogWriter | None = None
        self._started_utc = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        self._part = 0
        self.error: str | None = None
        self.counters: dict[str, int] = {"records": 0, "dropped": 0, "files": 0, "flushes": 0, "bytes": 0}
        self.path: Path | None = None

    # ---- the loop's side ----------------------------------------------------------------------
    def record(self, topic: str, t_host_s: float, body: dict, t_sensor_s: float | None = None) -> None:
        """Queue one record (never blocks; dropped and counted when recording stopped or the queue is full)."""
        if self.error is not None or len(self._queue) >= MAX_QUEUED_RECORDS:
            self.counters["dropped"] += 1
            return
        self._queue.append((topic, t_host_s, body, t_sensor_s))

    def record_frame(self, t_host_s: float, t_capture_s: float, image: np.ndarray, seq: int) -> None:
        """Queue a frame; it is encoded (``log.frame_encoding``) on the recorder's thread."""
        self.record("frame", t_host_s, _Frame(image, seq), t_capture_s)  # type: ignore[arg-type]

    @property
    def queued(self) -> int:
        """Records waiting for the thread."""
        return len(self._queue)

    def start(self) -> Recorder:
        """Open the first file and start the thread; an unusable directory becomes :attr:`error`."""
        self._open_next()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout_s: float = 10.0) -> None:
        """Write everything queued, flush and close the file (from the loop's thread, at shutdown)."""
        self._closing.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def status(self) -> dict:
        """For the daemon's status: the current file, counts, queue length, and the error if stopped."""
        return {"recording": self.error is None, "path": None if self.path is None else str(self.path),
                "error": self.error, "queued": len(self._queue), **self.counters}

    # ---- the thread ---------------------------------------------------------------------------
    def _run(self) -> None:
        lower_thread_priority(RECORDER_NICENESS)
        interval_s = self.section.flush_interval_s
        while True:
            closing = self._closing.is_set()
            self._write_queued()
            self._flush()
            if closing or self.error is not None:
                break
            self._closing.wait(interval_s)
        self._close_file()

    def _write_queued(self) -> None:
        queue = self._queue
        while queue and self.error is None:
            topic, t_host_s, body, t_sensor_s = queue.popleft()
            if type(body) is _Frame:
                body = records.frame_body(body.image, self.section.frame_encoding, self.section.jpeg_quality,
                                          body.seq)
            if self._writer is None:        # the previous part was full: the next one starts here
                self._open_next()
                if self._writer is None:
                    return
            try:
                self._writer.write(topic, t_host_s, body, t_sensor_s)
            except OSError as exc:          # a flush inside write (buffer full) met the disk's error
                self._fail(f"cannot write {self.path}: {exc.strerror or exc}")
                return
            self.counters["records"] += 1

    def _flush(self) -> None:
        if self._writer is None or self.error is not None:
            return
        try:
            self._writer.flush()
            self.counters["flushes"] += 1
            size = os.stat(self._writer.path).st_size
        except OSError as exc:
            self._fail(f"cannot write {self.path}: {exc.strerror or exc}")
            return
        self.counters["bytes"] = size
        if size >= self.section.max_file_bytes:
            self._close_file()

    def _open_next(self) -> None:
        self._part += 1
        path = self.directory / f"robotd-{self._started_utc}-{self._part:03d}.log"
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            self._writer = LogWriter(path, self._config, robotd.__version__,
                                     metadata={"source": "robotd", "part": self._part, **self._metadata},
                                     flush_each_record=False, buffer_bytes=1 << 62)
        except OSError as exc:
            self._fail(f"cannot record to {self.directory} (config key log.directory): {exc.strerror or exc}")
            return
        self.path = path
        self.counters["files"] += 1
        log.info("recording to %s", path)
        self._prune()

    def _prune(self) -> None:
        """Delete the oldest files beyond ``log.keep_files`` (names sort by start time and part)."""
        files = sorted(self.directory.glob(_FILE_PATTERN))
        for old in files[:max(0, len(files) - self.section.keep_files)]:
            try:
                old.unlink()
            except OSError as exc:
                log.warning("cannot delete old log %s: %s", old, exc.strerror or exc)

    def _close_file(self) -> None:
        writer, self._writer = self._writer, None
        if writer is None:
            return
        try:
            writer.close()
        except OSError as exc:
            self._fail(f"cannot write {self.path}: {exc.strerror or exc}")

    def _fail(self, reason: str) -> None:
        if self.error is not None:
            return
        self.error = reason
        self._queue.clear()
        log.error("recording stopped: %s", reason)
        try:
            self._on_error(reason)
        except Exception:       # the owner's bug must not kill the recorder's clean-up
            log.exception("recorder on_error callback failed")
