"""The robotd log: a framed, append-only record file that survives being cut or corrupted.

Layout (all integers little-endian; ``docs/log-format.md`` is the full specification)::

    file    = MAGIC (8 bytes) , header frame , { data frame }
    frame   = SYNC (4 bytes) , length N (uint32) , payload (N bytes) , CRC-32 (uint32)
    header payload = msgpack map   {"format", "schema_version", "software_version", "config", ...}
    data payload   = msgpack array [topic, seq, t_host_s, t_sensor_s or nil, body map]

The CRC-32 (zlib / IEEE 802.3) covers the length field and the payload, so a corrupted length is
caught as surely as a corrupted body. A reader that meets a bad frame searches forward for the next
SYNC marker whose frame checks out, so a torn or damaged record costs only itself; the byte ranges it
skipped are reported as :class:`Damage`.

The writer frames records into a user-space buffer and hands the buffer to the operating system
in one ``write`` call per :meth:`LogWriter.flush`. With ``flush_each_record`` (the default) every
record is flushed as it is written, so a process killed with SIGKILL loses at most the record it
was writing (which a reader then reports as a truncated tail); a recorder that flushes itself (for
example once a second from a thread) loses at most what it had not flushed.
"""

from __future__ import annotations

import functools
import mmap
import os
import stat
import struct
import threading
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, NamedTuple, cast

import msgpack
import numpy as np

import robotd
from robotd.errors import RobotdError

MAGIC = b"\x89RBTDLOG"
"""First 8 bytes of every log file: a non-ASCII byte (so no text tool mistakes it for text) + name."""

SYNC = b"\xc1RBL"
"""Marker opening every frame. 0xC1 is the one byte msgpack never uses, so a marker is rare inside
msgpack data; inside binary image data it can occur, which costs a failed CRC check, nothing more."""

FORMAT_NAME = "robotd-log"
SCHEMA_VERSION = 1
"""Version of the record layout and of the topic bodies (see :mod:`robotd.records`)."""

MAX_PAYLOAD_BYTES = 1 << 26
"""64 MiB: larger than any frame robotd writes (a raw 4K grey image is 8 MiB); a length field above
it is treated as corruption without reading that far."""

MAX_TIME_S = float(2**34)
"""Record times are finite and within +-2**34 s (544 years): more than any monotonic clock reaches,
and small enough for every consumer (MCAP's uint64 nanoseconds). The writer refuses others; the
reader reports a record with another time as damage ("time out of range")."""

DEFAULT_BUFFER_BYTES = 1 << 20
"""A writer that is not flushed per record flushes by itself once this much is buffered."""

_LENGTH = struct.Struct("<I")
_HEAD = struct.Struct("<4sI")   # sync marker, payload length
_FRAME_OVERHEAD_BYTES = len(SYNC) + 2 * _LENGTH.size
_new_tuple = tuple.__new__
_BLOB_BYTES = 1 << 16
"""A body whose ``data`` entry holds at least this many bytes (a camera frame) is packed and
framed without intermediate copies; smaller records are cheaper the plain way."""


class LogFormatError(RobotdError, ValueError):
    """A file that cannot be read as a robotd log at all; the message names the file."""


class Record(NamedTuple):
    """One intact data record.

    Attributes
    ----------
    topic : str
        One of :data:`robotd.records.TOPICS` (other topics are allowed and passed through).
    t_host_s : float
        Host monotonic time the data was received, seconds.
    t_sensor_s : float or None
        Sensor time (encoder sample time, image exposure time), seconds; None when there is none.
    seq : int
        Writer's sequence number: 0 for the first record of a file, +1 per record, all topics.
    body : dict
        The topic's body (see :mod:`robotd.records`).
    offset : int
        Byte offset of the record's frame in the file.
    """

    topic: str
    t_host_s: float
    t_sensor_s: float | None
    seq: int
    body: dict
    offset: int


class Damage(NamedTuple):
    """A byte range the reader skipped, with the reason (e.g. ``"CRC mismatch"``)."""

    offset: int
    length: int
    reason: str


class EncoderBlock(NamedTuple):
    """Consecutive intact ``encoder`` records, as columns (from :meth:`LogReader.stream`).

    Each array has one entry per record, in file order: ``offset`` (of its frame), ``seq``,
    ``t_host_s``, ``t_sensor_s``, and the body's ``left_ticks``, ``right_ticks``, ``mcu_seq``,
    ``mcu_time_us`` (int64; float64 for the times).
    """

    offset: np.ndarray
    seq: np.ndarray
    t_host_s: np.ndarray
    t_sensor_s: np.ndarray
    left_ticks: np.ndarray
    right_ticks: np.ndarray
    mcu_seq: np.ndarray
    mcu_time_us: np.ndarray

    def bodies(self) -> list[dict]:
        """The records' bodies, as :func:`robotd.records.encoder_body` builds them."""
        return [{"left_ticks": left, "right_ticks": right, "mcu_seq": seq, "mcu_time_us": time_us}
                for left, right, seq, time_us in zip(self.left_ticks.tolist(), self.right_ticks.tolist(),
                                                     self.mcu_seq.tolist(), self.mcu_time_us.tolist())]


# The msgpack payload of an encoder record as LogWriter writes it, as a template for the scanner:
# literal bytes, and the places of its integers (any msgpack unsigned width) and float64s.
_LIT, _INT, _F64 = 0, 1, 2


def _encoder_template() -> tuple[np.ndarray, np.ndarray]:
    """(ops (n, 2) int64: kind and literal length; literal bytes uint8) of an encoder payload."""
    def string(text: str) -> bytes:
        return bytes([0xA0 | len(text)]) + text.encode()     # msgpack fixstr

    parts = [(_LIT, b"\x95" + string("encoder")), (_INT, b""), (_F64, b""), (_F64, b""),
             (_LIT, b"\x84" + string("left_ticks")), (_INT, b""), (_LIT, string("right_ticks")), (_INT, b""),
             (_LIT, string("mcu_seq")), (_INT, b""), (_LIT, string("mcu_time_us")), (_INT, b"")]
    ops = np.array([(kind, len(literal)) for kind, literal in parts], dtype=np.int64)
    return ops, np.frombuffer(b"".join(literal for _, literal in parts), dtype=np.uint8).copy()


def _crc32_table() -> np.ndarray:
    """The byte table of zlib's CRC-32 (reflected polynomial 0xEDB88320)."""
    table = np.arange(256, dtype=np.uint64)
    for _ in range(8):
        table = np.where(table & 1, (table >> np.uint64(1)) ^ np.uint64(0xEDB88320), table >> np.uint64(1))
    return table.astype(np.int64)


def _scan_encoders(buf, pos, size, ops, literal, crc_table, offsets, ints, floats):
    """Decode consecutive intact encoder frames from ``pos`` (compiled by :func:`_encoder_scanner`).

    Checks each frame as the reader does (marker, length, CRC-32) and its payload against the
    template byte for byte; stops, without consuming it, at the first frame that is anything else
    (another topic, damage, another encoding), which the general path then reads. Returns
    (records decoded, position after them); column ``k`` of ``offsets`` (n,), ``ints`` (5, n: seq,
    left, right, mcu_seq, mcu_time_us) and ``floats`` (2, n: the bits of t_host_s, t_sensor_s) holds
    record ``k``.

    One loop on purpose (a numba kernel, about 100 lines): per-byte helper calls in the inner loops
    cost speed, and this scanner is most of the replay's reading time.
    """
    count = 0
    while count < offsets.shape[0] and pos + 12 <= size:
        if buf[pos] != 0xC1 or buf[pos + 1] != 0x52 or buf[pos + 2] != 0x42 or buf[pos + 3] != 0x4C:
            break
        length = (buf[pos + 4] | (buf[pos + 5] << 8) | (buf[pos + 6] << 16)) | (np.int64(buf[pos + 7]) << 24)
        end = pos + 12 + length
        if length > MAX_PAYLOAD_BYTES or end > size:
            break
        crc = np.int64(0xFFFFFFFF)
        for i in range(pos + 4, end - 4):
            crc = crc_table[(crc ^ buf[i]) & 0xFF] ^ (crc >> 8)
        stored = (buf[end - 4] | (buf[end - 3] << 8) | (buf[end - 2] << 16)) | (np.int64(buf[end - 1]) << 24)
        if (crc ^ 0xFFFFFFFF) != stored:
            break
        q = pos + 8
        stop = end - 4
        lit = 0
        n_int = 0
        n_float = 0
        ok = True
        for op in range(ops.shape[0]):
            kind = ops[op, 0]
            if kind == 0:
                n = ops[op, 1]
                if q + n > stop:
                    ok = False
                    break
                for i in range(n):
                    if buf[q + i] != literal[lit + i]:
                        ok = False
                        break
                if not ok:
                    break
                q += n
                lit += n
            elif kind == 1:
                if q >= stop:
                    ok = False
                    break
                b = buf[q]
                if b <= 0x7F:
                    width = 0
                    value = np.int64(b)
                elif b == 0xCC:
                    width = 1
                elif b == 0xCD:
                    width = 2
                elif b == 0xCE:
                    width = 4
                elif b == 0xCF:
                    width = 8
                else:
                    ok = False
                    break
                if q + 1 + width > stop or (width == 8 and buf[q + 1] >= 0x80):
                    ok = False          # beyond int64: the general path reads it
                    break
                if width:
                    value = np.int64(0)
                    for i in range(width):
                        value = (value << 8) | buf[q + 1 + i]
                ints[n_int, count] = value
                n_int += 1
                q += 1 + width
            else:
                if q + 9 > stop or buf[q] != 0xCB:
                    ok = False
                    break
                bits = np.uint64(0)
                for i in range(8):
                    bits = (bits << np.uint64(8)) | np.uint64(buf[q + 1 + i])
                if (bits >> np.uint64(52)) & np.uint64(0x7FF) >= np.uint64(1023 + 34):
                    ok = False          # NaN, infinite or |t| >= MAX_TIME_S: the general path reports it
                    break
                floats[n_float, count] = bits
                n_float += 1
                q += 9
        if not ok or q != stop:
            break
        offsets[count] = pos
        count += 1
        pos = end
    return count, pos


@functools.cache
def _encoder_scanner():
    """The compiled scanner and its constant tables (numba is imported only when a log is streamed)."""
    from robotd.vision.jit import njit_cached

    ops, literal = _encoder_template()
    return njit_cached()(_scan_encoders), ops, literal, _crc32_table()


def _pack_default(value: Any) -> Any:
    # Bodies are often built from numpy results; store them as plain msgpack numbers and arrays.
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot store a {type(value).__name__} in a log record")


def frame_parts(payload: bytes | memoryview) -> tuple[bytes, bytes]:
    """What goes before a payload (SYNC, length) and after it (CRC-32 of length + payload)."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ValueError(f"record of {len(payload)} bytes exceeds the {MAX_PAYLOAD_BYTES}-byte limit")
    length = _LENGTH.pack(len(payload))
    return SYNC + length, _LENGTH.pack(zlib.crc32(payload, zlib.crc32(length)))


def encode_frame(payload: bytes) -> bytes:
    """Frame a payload: SYNC, length, payload, CRC-32 of length + payload."""
    head, tail = frame_parts(payload)
    return b"".join((head, payload, tail))


def _check_time(value: float, name: str, topic: str) -> float:
    t_s = float(value)
    if not abs(t_s) < MAX_TIME_S:      # also False for NaN
        raise ValueError(f"'{topic}' record {name} {t_s!r} is not finite or beyond +-{MAX_TIME_S:g} s")
    return t_s


class LogWriter:
    """Write a robotd log, one frame per record, through a user-space buffer.

    Records are framed into a buffer; :meth:`flush` hands all of it to the operating system in one
    ``write`` call (and is safe to call from another thread than :meth:`write`, e.g. a recorder
    that writes from its event loop and flushes once a second from a thread); :meth:`close`
    flushes. The bytes on disk do not depend on when flushes happen.

    Parameters
    ----------
    path : str or Path
        File to create (an existing file is replaced).
    config : dict
        The configuration the run used, stored in the header (must be msgpack-serialisable).
    software_version : str
        Version of the software that wrote the log.
    metadata : dict, optional
        Extra header entries (e.g. ``{"source": "robotd-replay", "input": "run.log"}``). Keep
        wall-clock times out of it where outputs must be reproducible.
    flush_each_record : bool
        Flush after every record (one ``write`` call per record on the caller's thread: a crash then
        loses at most one record). False leaves flushing to the caller, and to the writer itself
        once ``buffer_bytes`` are buffered.
    buffer_bytes : int
        Without ``flush_each_record``: flush from :meth:`write` once the buffer holds this much.

    Examples
    --------
    >>> with LogWriter("run.log", config) as log:          # doctest: +SKIP
    ...     log.write("encoder", 12.001, {"left_ticks": 5, "right_ticks": 7}, t_sensor_s=12.0)
    """

    def __init__(self, path: str | Path, config: dict, software_version: str = robotd.__version__,
                 *, metadata: dict | None = None, flush_each_record: bool = True,
                 buffer_bytes: int = DEFAULT_BUFFER_BYTES) -> None:
        if not isinstance(config, dict):
            raise TypeError(f"log config must be a dict, got {type(config).__name__}")
        self.path = Path(path)
        self._packer = msgpack.Packer(use_bin_type=True, default=_pack_default)
        # For records carrying a large binary blob (camera frames): packed into one reused buffer
        # and framed from a view of it, so the blob is not copied into fresh bytes objects twice.
        self._blob_packer = msgpack.Packer(use_bin_type=True, default=_pack_default, autoreset=False)
        header = {"format": FORMAT_NAME, "schema_version": SCHEMA_VERSION,
                  "software_version": str(software_version), "config": config}
        for key, value in (metadata or {}).items():
            if key in header:
                raise ValueError(f"log metadata key '{key}' clashes with a header field")
            header[key] = value
        header_frame = encode_frame(self._packer.pack(header))
        self._flush_each_record = flush_each_record
        self._buffer_bytes = 0 if flush_each_record else max(0, int(buffer_bytes))   # 0: flush every record
        self._buffer = bytearray(MAGIC + header_frame)
        self._lock = threading.Lock()           # guards _buffer (write and flush may run on two threads)
        self._flush_lock = threading.Lock()     # one flush at a time, so buffers reach the file in order
        self._file = open(self.path, "wb", buffering=0)
        self._seq = 0
        self.flush()

    def write(self, topic: str, t_host_s: float, body: dict, t_sensor_s: float | None = None) -> int:
        """Append one record; returns its sequence number.

        Parameters
        ----------
        topic : str
            Record topic, e.g. ``"encoder"``.
        t_host_s : float
            Host monotonic receive time, seconds (finite, within +-:data:`MAX_TIME_S`).
        body : dict
            Topic body; numpy arrays and scalars are stored as msgpack arrays and numbers.
        t_sensor_s : float, optional
            Sensor or capture time, seconds.

        Raises
        ------
        ValueError
            If the log is closed, the topic is empty or a time is not finite or out of range.
        """
        if self._file.closed:
            raise ValueError(f"{self.path}: log is closed")
        if not isinstance(topic, str) or not topic:
            raise ValueError(f"log topic must be a non-empty string, got {topic!r}")
        if not isinstance(body, dict):
            raise TypeError(f"body of a '{topic}' record must be a dict, got {type(body).__name__}")
        host, sensor = float(t_host_s), None if t_sensor_s is None else float(t_sensor_s)
        if not (-MAX_TIME_S < host < MAX_TIME_S and (sensor is None or -MAX_TIME_S < sensor < MAX_TIME_S)):
            _check_time(host, "t_host_s", topic)    # inline above (per record); this names the culprit
            _check_time(sensor or 0.0, "t_sensor_s", topic)
        record = [topic, self._seq, host, sensor, body]
        blob = body.get("data")
        if type(blob) is bytes and len(blob) >= _BLOB_BYTES:
            self._append_blob_record(record)
        else:
            payload = self._packer.pack(record)
            head, tail = frame_parts(payload)
            if self._flush_each_record:     # the buffer stays empty: straight to the file, one write
                with self._flush_lock:
                    self._write_all(b"".join((head, payload, tail)))
            else:
                with self._lock:
                    self._buffer += head
                    self._buffer += payload
                    self._buffer += tail
        self._seq += 1
        if len(self._buffer) >= self._buffer_bytes and self._buffer:
            self.flush()
        return self._seq - 1

    def _append_blob_record(self, record: list) -> None:
        packer = self._blob_packer
        try:
            packer.pack(record)
            with packer.getbuffer() as payload:
                head, tail = frame_parts(payload)
                with self._lock:
                    self._buffer += head
                    self._buffer += payload
                    self._buffer += tail
        finally:
            packer.reset()

    def flush(self) -> None:
        """Write everything buffered to the file, in one ``write`` call when the system takes it
        whole (a write may be partial: the rest follows at once)."""
        with self._flush_lock:
            with self._lock:
                if not self._buffer:
                    return
                data, self._buffer = self._buffer, bytearray()
            self._write_all(data)

    def _write_all(self, data: bytes | bytearray) -> None:
        """Hand ``data`` to the file (call with ``_flush_lock`` held)."""
        done, view = 0, memoryview(data)
        try:
            while done < len(data):
                done += self._file.write(view[done:]) or 0
        except OSError as exc:      # name the file: a write error (a full disk) has no name
            raise OSError(exc.errno, exc.strerror, str(self.path)) from None
        finally:
            view.release()

    def close(self) -> None:
        """Flush and close the file (idempotent); the file is closed even when the flush fails."""
        if self._file.closed:
            return
        try:
            self.flush()
        finally:
            self._file.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


class LogReader:
    """Read a robotd log, yielding every intact record and reporting damaged byte ranges.

    Parameters
    ----------
    path : str or Path
        The log file. It may be cut anywhere or have corrupted bytes; only a file that is not a
        robotd log at all raises: not a regular file (a FIFO or a device is refused without
        reading it), empty, wrong magic and no frame anywhere, or an intact header with
        mistyped fields.

    Attributes
    ----------
    header : dict or None
        The header (``format``, ``schema_version``, ``software_version``, ``config``, metadata);
        None when the header frame is damaged.
    size_bytes : int
        File size when opened.

    Raises
    ------
    LogFormatError
        If the file cannot be opened, is not a robotd log, or has a newer schema version.
        Records with a time that is not finite or beyond +-:data:`MAX_TIME_S` are reported as
        damage ("time out of range"), like any other malformed record.

    Examples
    --------
    >>> with LogReader("run.log") as log:                    # doctest: +SKIP
    ...     for record in log.records(topics={"encoder"}):
    ...         print(record.t_sensor_s, record.body["left_ticks"])
    ...     print(log.damage)
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file = self._open_regular(self.path)
        self.size_bytes = os.fstat(self._file.fileno()).st_size
        if not self.size_bytes:
            self._file.close()
            raise LogFormatError(f"{self.path}: empty file, not a robotd log")
        self._data: mmap.mmap | bytes = (
            mmap.mmap(self._file.fileno(), 0, access=mmap.ACCESS_READ) if self.size_bytes else b"")
        # Frames are checked and decoded through slices of one view of the map, without copying
        # them out; no slice outlives the call that made it, so close() can release the map.
        self._view = memoryview(self._data)
        self._bytes: np.ndarray | None = None   # uint8 array over the view, for the encoder scanner
        self._damage: list[Damage] | None = None
        self.header: dict | None = None
        self._header_damage: list[Damage] = []
        self._start = self._read_header()

    @staticmethod
    def _open_regular(path: Path):
        """The file opened for reading, if it is a regular file (O_NONBLOCK: opening a FIFO
        without a writer would otherwise wait forever)."""
        try:
            fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
        except OSError as exc:
            raise LogFormatError(f"{path}: cannot open log: {exc.strerror or exc}") from None
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            os.close(fd)
            kind = "a directory" if stat.S_ISDIR(mode) else "not a regular file"
            raise LogFormatError(f"{path}: {kind}, not a robotd log")
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")

    @staticmethod
    def _header_problem(header: dict) -> str | None:
        """What is wrong with the fields of an intact header, or None."""
        for key, kind, name in (("software_version", str, "a string"), ("config", dict, "a map")):
            if key in header and not isinstance(header[key], kind):
                return f"header key '{key}' must be {name}, got {header[key]!r:.40}"
        if "config" not in header:
            return "header lacks key 'config'"
        return None

    def _read_header(self) -> int:
        """Check the magic and decode the header frame; returns where the data records start."""
        data, size = self._data, self.size_bytes
        if data[:len(MAGIC)] != MAGIC:
            if size < len(MAGIC) and MAGIC.startswith(bytes(data[:size])):
                if size:
                    self._header_damage.append(Damage(0, size, "truncated file header"))
                return size
            first = data.find(SYNC)
            if first < 0:
                self.close()
                raise LogFormatError(f"{self.path}: not a robotd log (no '{FORMAT_NAME}' magic)")
            self._header_damage.append(Damage(0, first, "bad magic"))
            return first
        start = len(MAGIC)
        end, reason = self._frame_at(start)
        if end:
            header = self._unpack_frame(start, end)
            if isinstance(header, dict) and header.get("format") == FORMAT_NAME:
                version = header.get("schema_version")
                if not isinstance(version, int) or version > SCHEMA_VERSION:
                    self.close()
                    raise LogFormatError(
                        f"{self.path}: log schema version {version!r} is not supported by this "
                        f"reader (robotd {robotd.__version__} reads versions up to {SCHEMA_VERSION})")
                problem = self._header_problem(header)
                if problem is not None:
                    self.close()
                    raise LogFormatError(f"{self.path}: {problem}")
                self.header = header
                return end
            reason = "malformed header"
        resync = self._next_sync(start)
        self._header_damage.append(Damage(start, resync - start, f"damaged header ({reason})"))
        return resync

    def _next_sync(self, after: int) -> int:
        found = self._data.find(SYNC, after + 1)
        return self.size_bytes if found < 0 else found

    def _frame_at(self, pos: int) -> tuple[int, str]:
        """Check the frame starting at ``pos``: (end offset, "") or (0, reason)."""
        data, size = self._data, self.size_bytes
        if pos + _FRAME_OVERHEAD_BYTES > size:
            marker = data[pos:pos + len(SYNC)]
            torn = SYNC.startswith(marker) if len(marker) < len(SYNC) else marker == SYNC
            return 0, "truncated record" if torn else "no sync marker"
        marker, length = _HEAD.unpack_from(data, pos)
        if marker != SYNC:
            return 0, "no sync marker"
        if length > MAX_PAYLOAD_BYTES:
            return 0, "implausible record length"
        end = pos + _FRAME_OVERHEAD_BYTES + length
        if end > size:
            return 0, "truncated record"
        if zlib.crc32(self._view[pos + 4:end - 4]) != _LENGTH.unpack_from(data, end - 4)[0]:
            return 0, "CRC mismatch"
        return end, ""

    def _unpack_frame(self, pos: int, end: int) -> Any:
        """The decoded payload of the checked frame ``pos .. end``, or None if it is not msgpack."""
        try:
            return msgpack.unpackb(self._view[pos + 8:end - 4], raw=False, strict_map_key=False)
        except (ValueError, msgpack.UnpackException):
            return None

    @staticmethod
    def _as_record(item: Any, offset: int) -> Record | None:
        if type(item) is not list or len(item) != 5:
            return None
        topic, seq, t_host, t_sensor, body = item
        if not (type(topic) is str and type(seq) is int and type(body) is dict
                and type(t_host) in (float, int) and (t_sensor is None or type(t_sensor) in (float, int))
                and -MAX_TIME_S < t_host < MAX_TIME_S
                and (t_sensor is None or -MAX_TIME_S < t_sensor < MAX_TIME_S)):
            return None
        # tuple.__new__ directly: the NamedTuple constructor is a Python-level call per record
        return _new_tuple(Record, (topic, float(t_host), None if t_sensor is None else float(t_sensor),
                                   seq, body, offset))

    def _record_at(self, pos: int) -> tuple[Record | None, int, str]:
        """The record of the frame at ``pos``: (record, end offset, "") or (None, 0, reason)."""
        end, reason = self._frame_at(pos)
        if not end:
            return None, 0, reason
        item = self._unpack_frame(pos, end)
        record = self._as_record(item, pos)
        if record is None:
            times = item[2:4] if type(item) is list and len(item) == 5 else ()
            if any(type(t) in (float, int) and not -MAX_TIME_S < t < MAX_TIME_S for t in times):
                return None, 0, "time out of range"
            return None, 0, "malformed record"
        return record, end, ""

    def records(self, topics: Iterable[str] | None = None) -> Iterator[Record]:
        """Yield the intact records in file order, optionally only those of some topics.

        A complete pass also fills :attr:`damage`.
        """
        # without blocks, _iterate yields Records only
        return cast(Iterator[Record], self._iterate(None if topics is None else frozenset(topics), blocks=False))

    def stream(self, block_records: int = 4096) -> Iterator[Record | EncoderBlock]:
        """Like :meth:`records`, but runs of consecutive encoder records come as :class:`EncoderBlock` s.

        The fast way through a long log (robotd-replay): encoder records, most of a log, are
        checked and decoded by a compiled scanner straight into arrays, with no Python object
        per record; any other record, and any encoder record the scanner does not recognise
        byte for byte, comes as a :class:`Record` as from :meth:`records`. Blocks hold at most
        ``block_records`` records.
        """
        return self._iterate(None, blocks=True, block_records=block_records)

    def _iterate(self, wanted: frozenset[str] | None, blocks: bool,
                 block_records: int = 0) -> Iterator[Record | EncoderBlock]:
        if self._file.closed:
            raise ValueError(f"{self.path}: log is closed")
        damage = list(self._header_damage)
        if blocks:
            scan, ops, literal, crc_table = _encoder_scanner()
            if self._bytes is None:
                self._bytes = np.frombuffer(self._view, dtype=np.uint8)
            offsets = np.empty(block_records, dtype=np.int64)
            ints = np.empty((5, block_records), dtype=np.int64)
            floats = np.empty((2, block_records), dtype=np.uint64)

        def skip(start: int, reason: str) -> int:
            stop = self._next_sync(start)
            if damage and damage[-1].offset + damage[-1].length == start:
                # One damaged stretch may hold several false sync markers: report it once.
                last = damage.pop()
                damage.append(Damage(last.offset, stop - last.offset, last.reason))
            else:
                if reason == "truncated record" and stop == self.size_bytes:
                    reason = "truncated record at end of file"
                damage.append(Damage(start, stop - start, reason))
            return stop

        pos, size = self._start, self.size_bytes
        data, view, as_record = self._data, self._view, self._as_record
        head, crc_of, crc32, unpackb = _HEAD.unpack_from, _LENGTH.unpack_from, zlib.crc32, msgpack.unpackb
        while pos < size:
            if blocks:
                count, end = scan(self._bytes, pos, size, ops, literal, crc_table, offsets, ints, floats)
                if count:
                    pos = end
                    columns = ints[:, :count].copy()
                    times = floats[:, :count].copy().view(np.float64)
                    yield EncoderBlock(offsets[:count].copy(), columns[0], times[0], times[1], *columns[1:])
                    continue
            # The intact frame, inline (this loop runs per record); _record_at names what is
            # wrong with any other. No view slice is kept across the yield (see close()).
            if pos + _FRAME_OVERHEAD_BYTES <= size:
                marker, length = head(data, pos)
                end = pos + _FRAME_OVERHEAD_BYTES + length
                if (marker == SYNC and length <= MAX_PAYLOAD_BYTES and end <= size
                        and crc32(view[pos + 4:end - 4]) == crc_of(data, end - 4)[0]):
                    try:
                        record = as_record(unpackb(view[pos + 8:end - 4], raw=False, strict_map_key=False), pos)
                    except (ValueError, msgpack.UnpackException):
                        record = None
                    if record is not None:
                        pos = end
                        if wanted is None or record.topic in wanted:
                            yield record
                        continue
            record, end, reason = self._record_at(pos)
            if record is None:
                pos = skip(pos, reason)
                continue
            pos = end
            if wanted is None or record.topic in wanted:
                yield record
        self._damage = damage

    def __iter__(self) -> Iterator[Record]:
        return self.records()

    @property
    def damage(self) -> list[Damage]:
        """Damaged byte ranges (offset, length, reason), in file order; scans the file if needed."""
        if self._damage is None:
            for _ in self.records(topics=()):
                pass
        return list(self._damage or [])

    def close(self) -> None:
        """Release the file (idempotent)."""
        self._bytes = None
        self._view.release()
        if isinstance(self._data, mmap.mmap) and not self._data.closed:
            self._data.close()
        if not self._file.closed:
            self._file.close()

    def __enter__(self) -> LogReader:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def copy_log(source: str | Path, target: str | Path, topics: Iterable[str] | None = None) -> int:
    """Copy a log's intact records (only those of ``topics``, if given) into a new log with the
    same header; returns the number of records copied.

    Raises
    ------
    LogFormatError
        If ``source`` is not a log or its header is damaged (there is no config to copy).
    """
    with LogReader(source) as log:
        header = log.header
        if header is None:
            raise LogFormatError(f"{source}: the header is damaged; nothing to copy it from")
        metadata = {k: v for k, v in header.items()
                    if k not in ("format", "schema_version", "software_version", "config")}
        count = 0
        with LogWriter(target, header["config"], header["software_version"], metadata=metadata,
                       flush_each_record=False) as out:
            for record in log.records(topics):
                out.write(record.topic, record.t_host_s, record.body, record.t_sensor_s)
                count += 1
    return count
