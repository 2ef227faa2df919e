"""The MCU serial protocol: messages, COBS framing with CRC-16, and a pure incremental decoder.

No I/O, no clocks, no threads: bytes in, messages out (and back). ``docs/mcu-protocol.md`` is the
specification a firmware author works from; this module is its host-side implementation and the
simulator's firmware uses it too.

Wire format of one frame::

    0x00 | COBS( type u8 | body | CRC-16 big-endian ) | 0x00

CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, not reflected, no final xor; check value 0x29B1 for
ASCII "123456789") over type and body. Sent most significant byte first, the CRC over the whole
decoded payload is then 0, which is the receiver's check. The leading delimiter ends whatever
garbage came before, so a frame after line noise is never lost; receivers ignore empty frames.
Bodies are little-endian.

Version 1.1 appends ``boot_id`` and ``reset_cause`` to :class:`McuHello` (the MCU sends them only
in answer to a HostHello of minor >= 1, so 1.0 hosts keep working); the decoder accepts both
layouts, and a 1.0 McuHello decodes with those two fields None.
"""

from __future__ import annotations

import binascii
import struct
from typing import NamedTuple

PROTOCOL_MAJOR = 1
PROTOCOL_MINOR = 1
# The first minor whose McuHello answer carries boot_id and reset_cause.
BOOT_ID_MINOR = 1

DELIMITER = b"\x00"
CRC_INIT = 0xFFFF
# type + longest body + CRC must fit in one COBS block (254 bytes) with room to spare; a frame
# longer than this is garbage or an attack on the buffer, never a message of this protocol.
MAX_PAYLOAD_BYTES = 64
MAX_ENCODED_BYTES = MAX_PAYLOAD_BYTES + 1           # COBS adds one byte per 254 payload bytes

# Status flags (Status.flags, u16).
FLAG_MOTOR_TIMEOUT = 1 << 0    # motors stopped: no velocity command within the command timeout
FLAG_ESTOP = 1 << 1            # emergency stop latched; only EmergencyStop(engaged=0) releases it
FLAG_RESET_POWER_ON = 1 << 2   # reset causes: set at boot, cleared by the next HostHello
FLAG_RESET_BROWNOUT = 1 << 3
FLAG_RESET_WATCHDOG = 1 << 4
FLAG_RX_ERRORS = 1 << 5        # the MCU dropped a bad frame from the host since its last Status
FLAG_MOTOR_FAULT = 1 << 6      # motor driver reports a fault (over-current, over-temperature)
RESET_FLAGS = FLAG_RESET_POWER_ON | FLAG_RESET_BROWNOUT | FLAG_RESET_WATCHDOG

FLAG_NAMES = {
    FLAG_MOTOR_TIMEOUT: "motor_timeout",
    FLAG_ESTOP: "estop",
    FLAG_RESET_POWER_ON: "reset_power_on",
    FLAG_RESET_BROWNOUT: "reset_brownout",
    FLAG_RESET_WATCHDOG: "reset_watchdog",
    FLAG_RX_ERRORS: "rx_errors",
    FLAG_MOTOR_FAULT: "motor_fault",
}


def flag_names(flags: int) -> tuple[str, ...]:
    """Names of the Status flags set in ``flags``, lowest bit first."""
    return tuple(name for bit, name in FLAG_NAMES.items() if flags & bit)


class HostHello(NamedTuple):
    """Host -> MCU, type 0x01: start of a session; the MCU answers with :class:`McuHello`."""

    protocol_major: int
    protocol_minor: int
    cmd_timeout_ms: int        # motors stop when no VelocityCommand arrives for this long


class McuHello(NamedTuple):
    """MCU -> host, type 0x02: the answer to HostHello, and sent unprompted once at boot.

    The last two fields exist from protocol 1.1 on; they are None in a 1.0 McuHello (11-byte body),
    which is also the layout of the unprompted boot McuHello.
    """

    protocol_major: int
    protocol_minor: int
    firmware_major: int
    firmware_minor: int
    firmware_patch: int
    cmd_timeout_ms: int        # the command timeout now in force
    sample_period_us: int      # encoder sample period
    boot_id: int | None = None       # u32 chosen at boot, different from the previous boot's
    reset_cause: int | None = None   # RESET_* flags of this boot, kept until the next boot


class EncoderReport(NamedTuple):
    """MCU -> host, type 0x10: one encoder sample, streamed from boot at the sample rate."""

    seq: int                   # u16, +1 per report, wraps
    mcu_time_us: int           # u32 MCU clock at the sample, wraps
    left_ticks: int            # u32 cumulative, wraps
    right_ticks: int           # u32 cumulative, wraps


class VelocityCommand(NamedTuple):
    """Host -> MCU, type 0x20: wheel surface speeds to hold, metres per second (float32)."""

    seq: int
    left_mps: float
    right_mps: float


class Heartbeat(NamedTuple):
    """Host -> MCU, type 0x21: the host is alive; the MCU answers with :class:`Status`."""

    seq: int


class EmergencyStop(NamedTuple):
    """Host -> MCU, type 0x22: 1 engages (latched, motors off), 0 releases."""

    engaged: int


class Status(NamedTuple):
    """MCU -> host, type 0x30: fault flags; sent on every change and in answer to a Heartbeat."""

    mcu_time_us: int
    flags: int                 # FLAG_* bits
    last_cmd_seq: int          # seq of the last VelocityCommand applied
    heartbeat_seq: int         # seq of the last Heartbeat received


Message = HostHello | McuHello | EncoderReport | VelocityCommand | Heartbeat | EmergencyStop | Status

# type id -> (class, body layout)
_LAYOUTS: dict[int, tuple[type, struct.Struct]] = {
    0x01: (HostHello, struct.Struct("<BBH")),
    0x02: (McuHello, struct.Struct("<BBBBBHIIH")),
    0x10: (EncoderReport, struct.Struct("<HIII")),
    0x20: (VelocityCommand, struct.Struct("<Hff")),
    0x21: (Heartbeat, struct.Struct("<H")),
    0x22: (EmergencyStop, struct.Struct("<B")),
    0x30: (Status, struct.Struct("<IHHH")),
}
TYPE_IDS: dict[type, int] = {cls: type_id for type_id, (cls, _) in _LAYOUTS.items()}
# Decoding needs the full payload length (type + body + CRC) and a tuple factory per type id.
_DECODE = {type_id: (cls, layout, 1 + layout.size + 2) for type_id, (cls, layout) in _LAYOUTS.items()}
# The McuHello of protocol 1.0 (and of every boot announcement): the 1.1 layout without its last
# two fields. Looked up only when a payload's length does not match its type's, so the encoder
# reports' path stays as short as it was.
_MCU_HELLO_1_0 = struct.Struct("<BBBBBHI")
_OLDER_LAYOUTS = {(0x02, 1 + _MCU_HELLO_1_0.size + 2): (McuHello, _MCU_HELLO_1_0)}


_crc_hqx = binascii.crc_hqx
_new_tuple = tuple.__new__       # builds a message NamedTuple without _make's Python-level checks


def crc16(data: bytes, crc: int = CRC_INIT) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (``binascii.crc_hqx`` is this CRC with the init given)."""
    return binascii.crc_hqx(data, crc)


def cobs_encode(data: bytes) -> bytes:
    """Consistent-overhead byte stuffing: ``data`` without any zero byte, one byte longer per 254."""
    out = bytearray()
    chunks = data.split(b"\x00")
    for chunk in chunks:
        # A full block (code 0xFF) carries 254 bytes and no implied zero after it.
        while len(chunk) >= 254:
            out.append(0xFF)
            out += chunk[:254]
            chunk = chunk[254:]
        out.append(len(chunk) + 1)
        out += chunk
    return bytes(out)


def cobs_decode(data: bytes) -> bytes | None:
    """Inverse of :func:`cobs_encode`; None when ``data`` is not valid COBS (a zero or a bad code)."""
    size = len(data)
    if size and data[0] == size:          # common case: the payload holds no zero byte
        return data[1:]
    # Without full (0xFF) blocks every code byte after the first stands for a zero in the
    # output, so decoding is: zero those positions and drop the first byte.
    out = bytearray(data)
    index = 0
    while index < size:
        code = out[index]
        if code == 0xFF:
            return _cobs_decode_blocks(data)
        if code == 0:
            return None
        out[index] = 0
        index += code
    return bytes(out[1:]) if index == size else None


def _cobs_decode_blocks(data: bytes) -> bytes | None:
    """General COBS decoding, block by block (needed when full 254-byte blocks occur)."""
    size = len(data)
    out = bytearray()
    index = 0
    while index < size:
        code = data[index]
        end = index + code
        if code == 0 or end > size:
            return None
        out += data[index + 1:end]
        if code != 0xFF and end < size:
            out.append(0)
        index = end
    return bytes(out)


def frame(payload: bytes) -> bytes:
    """Wrap an already CRC-terminated payload in COBS and delimiters."""
    return DELIMITER + cobs_encode(payload) + DELIMITER


def encode_payload(type_id: int, body: bytes) -> bytes:
    """One frame for any type id and body (also unknown ones, for tests and fault injection)."""
    payload = bytes((type_id,)) + body
    return frame(payload + crc16(payload).to_bytes(2, "big"))


def encode(message: Message) -> bytes:
    """The frame carrying ``message``, delimiters included.

    Raises
    ------
    ValueError
        When a field is out of range for its wire type (names the message).
    """
    type_id = TYPE_IDS.get(type(message))
    if type_id is None:
        raise ValueError(f"not a protocol message: {message!r}")
    layout = _LAYOUTS[type_id][1]
    fields: tuple = message
    if isinstance(message, McuHello) and message.boot_id is None and message.reset_cause is None:
        layout, fields = _MCU_HELLO_1_0, message[:7]
    try:
        body = layout.pack(*fields)
    except struct.error as exc:
        raise ValueError(f"cannot encode {message!r}: {exc}") from None
    return encode_payload(type_id, body)


class Decoder:
    """Incremental frame decoder with a bounded buffer; never raises on any input.

    Bad frames are dropped and counted in :attr:`errors` by kind: ``"crc"`` (checksum mismatch,
    including truncated frames), ``"framing"`` (invalid COBS or shorter than type + CRC),
    ``"oversize"`` (longer than ``max_encoded_bytes``; bytes are discarded up to the next
    delimiter), ``"unknown_type"`` and ``"length"`` (body size wrong for its type).
    :attr:`last_error` describes the latest one.

    Parameters
    ----------
    max_encoded_bytes : int
        Longest COBS-encoded frame accepted; it also bounds the buffered partial frame.
    """

    def __init__(self, max_encoded_bytes: int = MAX_ENCODED_BYTES) -> None:
        self.max_encoded_bytes = max_encoded_bytes
        self.errors: dict[str, int] = {"crc": 0, "framing": 0, "oversize": 0,
                                       "unknown_type": 0, "length": 0}
        self.frames = 0
        self.last_errors: dict[str, str] = {}
        self._pending = b""
        self._discarding = False      # inside an oversize frame: drop bytes up to the next 0x00

    def feed(self, data: bytes) -> list[Message]:
        """Consume ``data`` and return the messages completed by it, in order."""
        if self._discarding:
            end = data.find(0)
            if end < 0:
                return []
            data = data[end + 1:]
            self._discarding = False
        parts = (self._pending + data).split(b"\x00")
        self._pending = parts.pop()
        if len(self._pending) > self.max_encoded_bytes:
            self._pending = b""
            self._discarding = True
            self._error("oversize", f"frame longer than {self.max_encoded_bytes} bytes")
        messages: list[Message] = []
        for part in parts:
            if not part:
                continue                   # empty frame between back-to-back delimiters
            # The per-frame path is inlined: at 100k+ frames/s each call costs noticeably.
            if len(part) > self.max_encoded_bytes:
                self._error("oversize", f"frame of {len(part)} bytes, limit {self.max_encoded_bytes}")
                continue
            payload = cobs_decode(part)
            if payload is None or len(payload) < 3:
                self._error("framing", f"invalid frame of {len(part)} bytes")
            elif _crc_hqx(payload, CRC_INIT):
                self._error("crc", f"CRC mismatch in a {len(payload)}-byte payload (type 0x{payload[0]:02x}?)")
            elif (decoder := _DECODE.get(payload[0])) is None:
                self._error("unknown_type", f"unknown message type 0x{payload[0]:02x}")
            elif len(payload) != decoder[2]:
                older = _OLDER_LAYOUTS.get((payload[0], len(payload)))
                if older is not None:
                    messages.append(older[0](*older[1].unpack_from(payload, 1)))
                else:
                    self._error("length", f"{decoder[0].__name__} (type 0x{payload[0]:02x}) with "
                                          f"{len(payload) - 3}-byte body, expected {decoder[2] - 3}")
            else:
                messages.append(_new_tuple(decoder[0], decoder[1].unpack_from(payload, 1)))
        self.frames += len(messages)
        return messages

    def _error(self, kind: str, description: str) -> None:
        self.errors[kind] += 1
        self.last_errors[kind] = description
        return None
