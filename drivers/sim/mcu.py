"""Simulated MCU firmware: the other half of ``docs/mcu-protocol.md``, over a real pseudo-terminal.

The firmware owns a :class:`~drivers.sim.plant.DiffDrivePlant`, keeps its own microsecond clock
(with a drift in ppm, an offset, and jumps on demand), streams encoder samples from boot, applies
velocity commands, stops the motors on its own when commands stop for the command timeout, and
answers the handshake, heartbeats and emergency stops.

Device path: the pty's slave name (``/dev/pts/N``) changes each time the simulated cable is
replugged, so the simulator publishes a stable symlink (:attr:`SimulatedMcu.path`) and re-points
it on replug, as udev does for ``/dev/robot-mcu``. The link is configured with the symlink and
simply reopens it.

It runs either on its own thread in real time (:meth:`start`) or stepped by the caller
(:meth:`step`) for deterministic tests. Fault injection: :meth:`send_garbage`,
:meth:`send_bad_crc`, :meth:`send_oversize`, :meth:`send_truncated`, :meth:`send_unknown_type`,
:meth:`send_duplicate`, :meth:`hold_next_report`, :meth:`unplug` / :meth:`replug`, :meth:`reset`, :meth:`jump_clock`,
:meth:`set_motor_fault`, and a wrong protocol version (:meth:`set_protocol_version`, or from the
start through :class:`SimMcuConfig`).

Output goes through a transmit buffer of whole frames (``SimMcuConfig.tx_buffer_bytes``): a frame
that does not fit is dropped whole, never torn, as the firmware checklist of
``docs/mcu-protocol.md`` requires. ``SimMcuConfig.bridge_latency_s`` > 0 models a USB-serial bridge
with a latency timer (FTDI: 16 ms): bytes reach the host in batches that often.
"""

from __future__ import annotations

import errno
import math
import os
import select
import shutil
import tempfile
import threading
import time
import tty
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robotd.drivers.mcu import protocol
from robotd.drivers.mcu.protocol import (
    FLAG_ESTOP,
    FLAG_MOTOR_FAULT,
    FLAG_MOTOR_TIMEOUT,
    FLAG_RESET_BROWNOUT,
    FLAG_RESET_POWER_ON,
    FLAG_RESET_WATCHDOG,
    FLAG_RX_ERRORS,
    RESET_FLAGS,
    EmergencyStop,
    EncoderReport,
    Heartbeat,
    HostHello,
    McuHello,
    Status,
    VelocityCommand,
)
from robotd.drivers.samples import TICK_MODULUS
from robotd.drivers.sim.plant import DiffDrivePlant

RESET_CAUSES = {"power_on": FLAG_RESET_POWER_ON, "brownout": FLAG_RESET_BROWNOUT,
                "watchdog": FLAG_RESET_WATCHDOG}
# The firmware's accepted command-timeout range (HostHello.cmd_timeout_ms is clamped into it).
MIN_CMD_TIMEOUT_MS = 10
MAX_CMD_TIMEOUT_MS = 10_000


@dataclass(frozen=True)
class SimMcuConfig:
    """Firmware settings of the simulated MCU.

    Attributes
    ----------
    sample_rate_hz : float
        Encoder sample rate.
    clock_drift_ppm : float
        How fast the MCU crystal runs relative to the host clock, parts per million.
    clock_start_us : int
        MCU clock reading at power-on, microseconds (u32; start near 2**32 to exercise the wrap).
    default_cmd_timeout_s : float
        Command timeout in force until a HostHello sets one, seconds.
    firmware_version : tuple of int
        (major, minor, patch) reported in McuHello.
    protocol_major, protocol_minor : int
        Protocol version reported in McuHello (set a wrong major to test the host's refusal,
        minor 0 for a firmware without boot identifiers).
    tx_buffer_bytes : int
        Size of the firmware's transmit buffer, bytes; frames that do not fit are dropped whole.
    bridge_latency_s : float
        0 delivers every frame at once; > 0 holds the output and delivers it in batches this
        often, as a USB-serial bridge's latency timer does (checked at every firmware step and,
        in real-time mode, on its own schedule).
    """

    sample_rate_hz: float = 200.0
    clock_drift_ppm: float = 0.0
    clock_start_us: int = 0
    default_cmd_timeout_s: float = 0.25
    firmware_version: tuple[int, int, int] = (1, 0, 0)
    protocol_major: int = protocol.PROTOCOL_MAJOR
    protocol_minor: int = protocol.PROTOCOL_MINOR
    tx_buffer_bytes: int = 1024
    bridge_latency_s: float = 0.0

    def __post_init__(self) -> None:
        if not self.sample_rate_hz > 0:
            raise ValueError(f"SimMcuConfig.sample_rate_hz must be > 0, got {self.sample_rate_hz!r}")
        if not self.tx_buffer_bytes >= 2 * protocol.MAX_ENCODED_BYTES + 4:
            raise ValueError(f"SimMcuConfig.tx_buffer_bytes must hold two frames (>= "
                             f"{2 * protocol.MAX_ENCODED_BYTES + 4}), got {self.tx_buffer_bytes!r}")
        if not (math.isfinite(self.bridge_latency_s) and 0 <= self.bridge_latency_s <= 1.0):
            raise ValueError(f"SimMcuConfig.bridge_latency_s must be within [0, 1] s, got {self.bridge_latency_s!r}")
        if not 0 <= self.clock_start_us < 2**32:
            raise ValueError(f"SimMcuConfig.clock_start_us must be a u32, got {self.clock_start_us!r}")


class SimulatedMcu:
    """Simulated MCU firmware speaking the protocol on a pty; see the module docstring.

    Parameters
    ----------
    plant : DiffDrivePlant
        The robot the firmware drives; stepped only by this object.
    config : SimMcuConfig
        Firmware settings.
    path : str or Path, optional
        Where to put the stable device symlink; a fresh temporary directory when omitted.
    seed : int
        Seed for the bytes of injected garbage.
    clock : callable
        Host monotonic clock used in real-time mode and for truth time stamps, seconds.
    on_step : callable, optional
        Called as ``on_step(t_host_s, (x_m, y_m, yaw_rad))`` after every plant step, on the
        firmware's thread (keep it quick): the truth for recorders and the simulated camera.
    """

    COMMAND_LOG_LENGTH = 1000

    def __init__(self, plant: DiffDrivePlant, config: SimMcuConfig = SimMcuConfig(), *,
                 path: str | Path | None = None, seed: int = 0, clock: Callable[[], float] = time.monotonic,
                 on_step: Callable[[float, tuple[float, float, float]], None] | None = None) -> None:
        self.plant = plant
        self.config = config
        self._clock = clock
        self._on_step = on_step
        # (firmware seconds since boot, command) of the latest velocity commands applied
        self.command_log: deque[tuple[float, VelocityCommand]] = deque(maxlen=self.COMMAND_LOG_LENGTH)
        self._rng = np.random.default_rng(seed)
        self._boot_rng = np.random.default_rng([seed, 0xB007])     # boot ids, apart from the noise
        self.boot_id = 0
        self._lock = threading.RLock()
        self._own_dir = None
        if path is None:
            self._own_dir = Path(tempfile.mkdtemp(prefix="robotd-sim-"))
            path = self._own_dir / "mcu"
        self.path = Path(path)
        self._master_fd: int | None = None
        self._slave_fd: int | None = None
        self.pty_path: str | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._elapsed_s = 0.0           # true time since power-on (drives the MCU clock)
        self._clock_jump_us = 0
        self._truth_t_s = self._clock()
        self.bytes_dropped = 0           # frames dropped whole: unplugged, or the transmit buffer full
        self.commands_received = 0       # VelocityCommands applied
        self._tx = bytearray()           # whole frames not yet taken by the pty
        self._last_flush_s = 0.0         # firmware time of the latest delivery to the pty
        self._protocol_version = (config.protocol_major, config.protocol_minor)
        self._boot(FLAG_RESET_POWER_ON)
        self.replug()
        self._announce_boot()

    # ---- lifecycle -------------------------------------------------------------------------

    def start(self) -> SimulatedMcu:
        """Run the firmware on its own thread in real time (samples at the configured rate)."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="sim-mcu", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread, unplug, and remove the symlink (and its directory if we made it)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self.unplug()
        if self._own_dir is not None:
            shutil.rmtree(self._own_dir, ignore_errors=True)

    def __enter__(self) -> SimulatedMcu:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def step(self, dt_s: float, wait_input_s: float = 0.0) -> None:
        """Manual mode: advance the firmware and the plant by ``dt_s`` and send one sample.

        Parameters
        ----------
        dt_s : float
            Firmware time to advance, seconds.
        wait_input_s : float
            First wait up to this long for bytes from the host (the pty hands them over
            asynchronously), so a test can write a command and step deterministically.
        """
        master_fd = self._master_fd
        if wait_input_s > 0 and master_fd is not None:
            select.select([master_fd], [], [], wait_input_s)
        with self._lock:
            self._advance(dt_s)

    def _run(self) -> None:
        period_s = 1.0 / self.config.sample_rate_hz
        latency_s = self.config.bridge_latency_s
        last_s = self._clock()
        next_s = last_s + period_s
        next_flush_s = last_s + latency_s if latency_s > 0 else math.inf
        while not self._stop.wait(max(0.0, min(next_s, next_flush_s) - self._clock())):
            now_s = self._clock()
            if now_s >= next_s:
                with self._lock:
                    self._advance(now_s - last_s)
                last_s = now_s
                # Keep the schedule, but after a stall resume from now instead of bursting.
                next_s = max(next_s + period_s, now_s)
            if now_s >= next_flush_s:
                with self._lock:
                    self._flush()
                next_flush_s = max(next_flush_s + latency_s, now_s)

    # ---- truth and firmware state ----------------------------------------------------------

    def truth(self) -> tuple[float, tuple[float, float, float]]:
        """(host monotonic time of the latest plant step, true pose (x_m, y_m, yaw_rad))."""
        with self._lock:
            return self._truth_t_s, self.plant.pose

    @property
    def mcu_time_us(self) -> int:
        """The MCU clock now, microseconds (u32, wrapping)."""
        rate = 1.0 + self.config.clock_drift_ppm * 1e-6
        return (self._boot_clock_us + round(self._elapsed_s * rate * 1e6) + self._clock_jump_us) % 2**32

    @property
    def flags(self) -> int:
        """Status flags as the firmware would report them now."""
        return self._flags

    @property
    def motor_targets_mps(self) -> tuple[float, float]:
        """Wheel speeds the firmware currently drives toward (zero when timed out, e-stopped or faulted)."""
        if self._flags & (FLAG_MOTOR_TIMEOUT | FLAG_ESTOP | FLAG_MOTOR_FAULT):
            return 0.0, 0.0
        return self._target_mps

    @property
    def cmd_timeout_s(self) -> float:
        """The command timeout in force, seconds."""
        return self._cmd_timeout_us * 1e-6

    # ---- fault injection -------------------------------------------------------------------

    def send_garbage(self, n_bytes: int = 64) -> bytes:
        """Write ``n_bytes`` of random line noise (zeros included) and return them."""
        noise = self._rng.integers(0, 256, n_bytes, dtype=np.uint8).tobytes()
        self._write(noise)
        return noise

    def send_bad_crc(self) -> None:
        """Send the next encoder sample with a corrupted CRC (the host must drop it)."""
        with self._lock:
            report = self._next_report()
            body = protocol.encode(report)
            payload = protocol.cobs_decode(body.strip(b"\x00"))
            assert payload is not None               # our own frame
            corrupted = payload[:-1] + bytes((payload[-1] ^ 0x5A,))
            self._write(protocol.frame(corrupted))

    def send_oversize(self, n_bytes: int = 600) -> None:
        """Send a frame of ``n_bytes`` non-zero bytes, far above the protocol's frame limit."""
        self._write(b"\x00" + bytes(self._rng.integers(1, 256, n_bytes, dtype=np.uint8)) + b"\x00")

    def send_truncated(self) -> None:
        """Send the first half of an encoder frame, then a delimiter (a torn frame)."""
        with self._lock:
            frame = protocol.encode(self._next_report())
            self._write(frame[: len(frame) // 2] + b"\x00")

    def send_unknown_type(self, type_id: int = 0x7E, body: bytes = b"\x01\x02\x03") -> None:
        """Send a well-formed frame of a message type this protocol version does not define."""
        self._write(protocol.encode_payload(type_id, body))

    def hold_next_report(self, count: int = 1) -> None:
        """Send the next report late, after ``count`` later ones (out of order, as a reordering bridge would)."""
        with self._lock:
            self._hold_for = count

    def send_duplicate(self, back: int = 0) -> None:
        """Send again the report sent ``back`` reports ago (0: the latest), as a repeating bridge would."""
        with self._lock:
            self._write(protocol.encode(self._sent_reports[-1 - back]))

    def set_motor_fault(self, active: bool) -> None:
        """The motor driver reports a fault (True) or its end (False); see the firmware checklist."""
        with self._lock:
            if active:
                self._target_mps = (0.0, 0.0)
                self._set_flags(self._flags | FLAG_MOTOR_FAULT)
            else:
                self._set_flags(self._flags & ~FLAG_MOTOR_FAULT)

    def set_protocol_version(self, major: int, minor: int) -> None:
        """Reflash the firmware with another protocol version: it answers the next HostHello with it."""
        with self._lock:
            self._protocol_version = (major, minor)

    def jump_clock(self, delta_s: float) -> None:
        """Make the MCU clock jump by ``delta_s`` (forward or backward) without a reset."""
        with self._lock:
            self._clock_jump_us += round(delta_s * 1e6)

    def reset(self, cause: str = "power_on", announce: bool = True, clock_continues: bool = False) -> None:
        """Reboot the firmware: clock, sequence and tick counters restart; motors stop.

        Parameters
        ----------
        cause : str
            "power_on", "brownout" or "watchdog": the reset flag in the next Status.
        announce : bool
            False models the boot McuHello and Status being lost on the line, so the host can
            only tell from the restarted timestamps and sequence numbers.
        clock_continues : bool
            True models a timer that a reset does not restart: ``mcu_time_us`` runs on while the
            sequence numbers and ticks start over.
        """
        if cause not in RESET_CAUSES:
            raise ValueError(f"reset cause must be one of {sorted(RESET_CAUSES)}, got {cause!r}")
        with self._lock:
            clock_us = self.mcu_time_us
            self._boot(RESET_CAUSES[cause])
            if clock_continues:
                self._boot_clock_us = clock_us
            if announce:
                self._announce_boot()

    def unplug(self) -> None:
        """Pull the cable: close the pty (the host's reads fail) and remove the symlink."""
        with self._lock:
            for fd in (self._master_fd, self._slave_fd):
                if fd is not None:
                    os.close(fd)
            self._master_fd = self._slave_fd = None
            self.pty_path = None
            self.bytes_dropped += len(self._tx)
            self._tx.clear()
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass

    def replug(self) -> None:
        """Plug the cable back in: a new pty, and the symlink re-pointed at it.

        The firmware kept running while unplugged (a USB-serial adapter was pulled, not the MCU's
        power): no reboot, counters and clock continue.
        """
        with self._lock:
            if self._master_fd is not None:
                return
            master_fd, slave_fd = os.openpty()
            # Raw from the start: a cooked pty would echo the host's bytes back and turn 0x0a
            # into 0x0d 0x0a before the host has opened (and configured) its end.
            tty.setraw(slave_fd)
            os.set_blocking(master_fd, False)
            self._master_fd, self._slave_fd = master_fd, slave_fd
            self.pty_path = os.ttyname(slave_fd)
            # Atomic re-point, so the host never sees a half-made link.
            temp = self.path.with_name(self.path.name + ".new")
            temp.unlink(missing_ok=True)
            temp.symlink_to(self.pty_path)
            os.replace(temp, self.path)

    # ---- firmware --------------------------------------------------------------------------

    def _boot(self, reset_flag: int) -> None:
        previous_boot_id = self.boot_id
        while self.boot_id == previous_boot_id:        # differs from the previous boot's, always
            self.boot_id = int(self._boot_rng.integers(0, 2**32))
        self._reset_cause = reset_flag
        self._sent_reports: deque[EncoderReport] = deque(maxlen=64)
        self._hold_for = 0                               # hold_next_report(): reports still to pass it
        self._held: tuple[int, bytes] | None = None      # (reports still to pass it, its frame)
        self._boot_clock_us = self.config.clock_start_us if reset_flag == FLAG_RESET_POWER_ON else 0
        self._elapsed_s = 0.0
        self._clock_jump_us = 0
        self._seq = 0
        self._tick_base = self.plant.ticks          # counters restart at zero
        self._decoder = protocol.Decoder()
        self._rx_errors_seen = 0
        self._session_open = False
        self._cmd_timeout_us = round(self.config.default_cmd_timeout_s * 1e6)
        self._last_cmd_us: int | None = None
        self._last_cmd_seq = 0
        self._heartbeat_seq = 0
        self._target_mps = (0.0, 0.0)
        # No command yet: the motors are held stopped exactly as after a timeout.
        self._flags = reset_flag | FLAG_MOTOR_TIMEOUT

    def _announce_boot(self) -> None:
        self._write(b"\x00" + protocol.encode(self._hello(host_minor=None)))
        self._send_status()

    def _hello(self, host_minor: int | None) -> McuHello:
        """The McuHello: in the 1.1 layout (with the boot id) only to a host that speaks 1.1."""
        major, minor, patch = self.config.firmware_version
        hello = McuHello(*self._protocol_version, major, minor, patch,
                         self._cmd_timeout_us // 1000, round(1e6 / self.config.sample_rate_hz))
        if host_minor is None or min(host_minor, self._protocol_version[1]) < protocol.BOOT_ID_MINOR:
            return hello
        return hello._replace(boot_id=self.boot_id, reset_cause=self._reset_cause)

    def _advance(self, dt_s: float) -> None:
        self._elapsed_s += dt_s
        self._truth_t_s = self._clock()
        self._receive()
        self._check_timeout()
        left_mps, right_mps = self.motor_targets_mps
        self.plant.step(dt_s, left_mps, right_mps)
        self._send_report(self._next_report())
        if self.config.bridge_latency_s == 0 or self._elapsed_s - self._last_flush_s >= self.config.bridge_latency_s:
            self._flush()
        if self._on_step is not None:
            self._on_step(self._truth_t_s, self.plant.pose)

    def _send_report(self, report: EncoderReport) -> None:
        if self._hold_for:
            self._held, self._hold_for = (self._hold_for, protocol.encode(report)), 0
            return
        self._write(protocol.encode(report))
        if self._held is not None:
            remaining, frame = self._held
            self._held = (remaining - 1, frame) if remaining > 1 else None
            if remaining <= 1:
                self._write(frame)

    def _next_report(self) -> EncoderReport:
        left, right = self.plant.ticks
        report = EncoderReport(self._seq, self.mcu_time_us, (left - self._tick_base[0]) % TICK_MODULUS,
                               (right - self._tick_base[1]) % TICK_MODULUS)
        self._seq = (self._seq + 1) & 0xFFFF
        self._sent_reports.append(report)
        return report

    def _receive(self) -> None:
        if self._master_fd is None:
            return
        chunks = []
        while True:
            try:
                data = os.read(self._master_fd, 4096)
            except BlockingIOError:
                break
            except OSError as exc:
                if exc.errno == errno.EIO:      # Linux: no slave open; nothing to read
                    break
                raise
            if not data:
                break
            chunks.append(data)
        for message in self._decoder.feed(b"".join(chunks)):
            self._handle(message)
        errors = sum(self._decoder.errors.values())
        if errors != self._rx_errors_seen:
            self._rx_errors_seen = errors
            self._set_flags(self._flags | FLAG_RX_ERRORS)

    def _handle(self, message) -> None:
        if isinstance(message, HostHello):
            # Always answer, so a host with another major version can say why it cannot talk.
            if message.protocol_major == self._protocol_version[0]:
                self._session_open = True
                if message.cmd_timeout_ms:
                    timeout_ms = min(max(message.cmd_timeout_ms, MIN_CMD_TIMEOUT_MS), MAX_CMD_TIMEOUT_MS)
                    self._cmd_timeout_us = timeout_ms * 1000
            self._write(protocol.encode(self._hello(host_minor=message.protocol_minor)))
            if message.protocol_major == self._protocol_version[0]:
                self._set_flags(self._flags & ~RESET_FLAGS)
        elif isinstance(message, VelocityCommand):
            self._apply_command(message)
        elif isinstance(message, Heartbeat):
            self._heartbeat_seq = message.seq
            self._send_status()
        elif isinstance(message, EmergencyStop):
            # Any non-zero value engages (a corrupted release must not release); every
            # EmergencyStop is answered with one Status, so the host sees it confirmed.
            if message.engaged:
                self._target_mps = (0.0, 0.0)
                self._flags |= FLAG_ESTOP
            else:
                self._flags &= ~FLAG_ESTOP
            self._send_status()

    def _apply_command(self, command: VelocityCommand) -> None:
        """Apply a VelocityCommand, or ignore it: only applied commands feed the deadman."""
        if not (math.isfinite(command.left_mps) and math.isfinite(command.right_mps)):
            self._set_flags(self._flags | FLAG_RX_ERRORS)     # invalid: dropped like a bad frame
            return
        if not self._session_open or self._flags & (FLAG_ESTOP | FLAG_MOTOR_FAULT):
            return
        self.commands_received += 1
        self._last_cmd_seq = command.seq
        self._last_cmd_us = self._elapsed_us()
        self.command_log.append((self._elapsed_s, command))
        self._target_mps = (command.left_mps, command.right_mps)
        self._set_flags(self._flags & ~FLAG_MOTOR_TIMEOUT)

    def _elapsed_us(self) -> int:
        # Timeouts run on the firmware's own monotonic time (a clock jump must not trip them).
        return round(self._elapsed_s * 1e6)

    def _check_timeout(self) -> None:
        if self._last_cmd_us is not None and not self._flags & FLAG_MOTOR_TIMEOUT:
            if self._elapsed_us() - self._last_cmd_us > self._cmd_timeout_us:
                self._target_mps = (0.0, 0.0)
                self._set_flags(self._flags | FLAG_MOTOR_TIMEOUT)

    def _set_flags(self, flags: int) -> None:
        if flags != self._flags:
            self._flags = flags
            self._send_status()

    def _send_status(self) -> None:
        self._write(protocol.encode(Status(self.mcu_time_us, self._flags, self._last_cmd_seq,
                                           self._heartbeat_seq)))
        # RX errors are reported once per Status, then counted afresh.
        self._flags &= ~FLAG_RX_ERRORS

    def _write(self, data: bytes) -> None:
        """Queue one whole frame (or injected bytes) for the wire, or drop it whole."""
        with self._lock:
            if self._master_fd is None or len(self._tx) + len(data) > self.config.tx_buffer_bytes:
                self.bytes_dropped += len(data)      # unplugged, or the host is not reading
                return
            self._tx += data
            if self.config.bridge_latency_s == 0:
                self._flush()

    def _flush(self) -> None:
        """Hand the buffered bytes to the pty (the wire); what it does not take stays queued."""
        self._last_flush_s = self._elapsed_s
        if self._master_fd is None or not self._tx:
            return
        try:
            written = os.write(self._master_fd, self._tx)
        except BlockingIOError:
            written = 0
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            # Linux: no one has the pty open; what was sent is lost, as on an unconnected UART.
            self.bytes_dropped += len(self._tx)
            written = len(self._tx)
        del self._tx[:written]
