"""The MCU link: owns the serial port, its threads, the handshake, reconnects and commands.

Two threads, so nothing slow can stall the serial path, and nothing the owner calls writes to the
port on the owner's thread:

* the reader opens the port with ``serial.serial_for_url`` (a device path, a pty, ``socket://``),
  shakes hands, decodes frames, drops repeated and late reports (``drivers/mcu/sequence.py``),
  maps MCU timestamps to the host clock and delivers
  :class:`~drivers.samples.EncoderSample` objects; on an unplug (``SerialException``) or a refused
  handshake it closes the port and retries with capped exponential backoff;
* the ticker sends the rate-limited velocity command at a steady rate, heartbeats and emergency
  stops, and marks odometry stale when samples stop.

Everything that happens is reported through ``on_event`` as a :class:`LinkEvent` whose ``kind`` is
a :class:`LinkEventKind`: state changes (connecting / handshaking / up / stale / down with the
reason), MCU resets, clock jumps, MCU status flags, protocol errors. Callbacks run on the link's
threads and must return quickly; hand work to a queue (:func:`asyncio_sink` bridges to asyncio).

For an asyncio owner (the daemon)
---------------------------------
* ``sink = asyncio_sink(loop, queue)``; ``McuLink(url, config, on_sample=sink, on_event=sink)``:
  one sink for both keeps their order, so a ``MCU_RESET`` event always precedes the first sample of
  the new boot. The sink wakes the loop once per batch (all items that arrived since the previous
  wake-up go into the queue in one callback), bounds what is queued, and counts what it drops
  (``AsyncioSink.dropped``, also ``McuLink.counters["sink_dropped"]``); events pass the bound
  (only a loop that stopped running loses them).
* ``LinkEventKind.MCU_RESET``: the MCU rebooted (seen live, or after a reconnect from its boot id):
  tick counters restarted from zero and the clock mapping started over; re-anchor odometry (e.g.
  ``Estimator.reanchor_encoders()``) before integrating the next sample, never integrate the jump.
  ``CLOCK_JUMP``: only timestamps jumped, ticks are continuous.
* :meth:`McuLink.set_velocity` and :meth:`McuLink.emergency_stop` only take a lock for a few
  microseconds and return: the ticker thread does the writing. An e-stop wakes the ticker at once
  (its frame is on the wire a median 0.3 ms after the call, measured by ``python -m
  robotd.tools.bench.link``; a write stuck at that moment delays it by at most its 0.5 s write
  timeout, and the firmware's deadman is still there), and is repeated with every command tick until the MCU's Status confirms it.
* Each :class:`~drivers.samples.EncoderSample` carries ``t_s`` (sampling instant, host clock) and
  ``t_received_s`` (when its bytes were read).
"""

from __future__ import annotations

import asyncio
import enum
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import serial

from robotd.drivers.mcu import protocol
from robotd.drivers.mcu.clock import ClockMapper
from robotd.drivers.mcu.protocol import (
    FLAG_ESTOP,
    FLAG_MOTOR_FAULT,
    FLAG_MOTOR_TIMEOUT,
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
from robotd.drivers.mcu.sequence import MCU_CLOCK_MODULUS, Order, ReportOrder
from robotd.drivers.samples import EncoderSample
from robotd.errors import RobotdError

log = logging.getLogger(__name__)

# Messages read while waiting for the McuHello (the MCU streams from boot) are kept, up to this
# many, and handled once the handshake is accepted; older ones show up as a sequence gap (lost).
HANDSHAKE_BACKLOG = 1024
# An AsyncioSink lets events pass its bound up to this many times the bound.
EVENT_CAP_FACTOR = 10
# A protocol_error (version skew) is reported at the first occurrence per connection and kind, then
# at most this often, seconds, while it persists.
PROTOCOL_EVENT_REPEAT_S = 60.0


class LinkState(str, enum.Enum):  # noqa: UP042 (str() of a member is its qualified name in messages)
    """Where the link is in its life cycle."""

    CONNECTING = "connecting"     # opening the port
    HANDSHAKING = "handshaking"   # port open, waiting for McuHello
    UP = "up"                     # samples flowing
    STALE = "stale"               # handshake done, but no sample for stale_after_periods
    DOWN = "down"                 # no usable port; ``reason`` says why; retrying


class LinkEventKind(enum.StrEnum):
    """What a :class:`LinkEvent` reports; each value equals the plain string it replaced, so
    ``event.kind == "mcu_reset"`` and log lines are unchanged."""

    STATE = "state"                    # ``state`` changed
    MCU_RESET = "mcu_reset"            # the MCU rebooted: ticks and timestamps restarted; re-anchor odometry
    CLOCK_JUMP = "clock_jump"          # MCU timestamps jumped; ticks continuous; clock mapping restarted
    MCU_STATUS = "mcu_status"          # the MCU's Status flags changed
    PROTOCOL_ERROR = "protocol_error"  # unknown message type or wrong body size: version skew
    SAMPLES_LOST = "samples_lost"      # reports lost over more MCU time than the stale allowance; ticks continuous


@dataclass(frozen=True)
class LinkEvent:
    """Something the link wants its owner to know.

    Attributes
    ----------
    t_s : float
        Host monotonic time of the event, seconds.
    kind : LinkEventKind
        What happened (see :class:`LinkEventKind`).
    state : LinkState
        The link state after the event.
    message : str
        Human-readable detail; for DOWN, the reason (names the device and the config key).
    flags : int
        The latest MCU Status flags (``protocol.FLAG_*``).
    """

    t_s: float
    kind: LinkEventKind
    state: LinkState
    message: str
    flags: int = 0


@dataclass(frozen=True)
class LinkConfig:
    """Link settings; every limit has its unit in its name.

    Attributes
    ----------
    baudrate : int
        Serial speed (ignored by ptys and sockets).
    cmd_timeout_s : float
        Sent to the MCU in HostHello: it stops the motors when commands stop for this long.
    command_period_s : float
        Velocity commands are sent this often while the link is up (well inside cmd_timeout_s).
    heartbeat_period_s : float
        Heartbeats (answered by Status) are sent this often.
    stale_after_periods : float
        Odometry is stale when no sample arrived for ``transport_latency_s`` plus this many MCU
        sample periods (the period the MCU reports in its McuHello); see :meth:`stale_threshold_s`.
    transport_latency_s : float
        Longest time the transport may hold received bytes before the host can read them, plus
        the reader thread's own delays: a USB-serial bridge's latency timer (FTDI: 16 ms by
        default), USB polling (1 ms), Python's GIL switch interval (5 ms) and scheduling; >= 0.
    stale_after_s : float or None
        A fixed staleness threshold in seconds instead (when not None).
    max_wheel_speed_mps, max_wheel_accel_mps2 : float
        Commands are clipped to the speed and ramped at the acceleration limit.
    handshake_timeout_s : float
        Give up on a port whose MCU does not answer HostHello within this time.
    hello_retry_s : float
        Resend HostHello this often while handshaking (the MCU may still be booting).
    backoff_initial_s, backoff_max_s : float
        Reconnect delays double from initial to max; max bounds how long a reappeared device
        waits (target: link back within 1 s).
    read_timeout_s : float
        Longest a blocking read waits, so the reader notices close() and handshake timeouts.
    config_key : str
        The config key naming the device, quoted in error messages.
    """

    baudrate: int = 115200
    cmd_timeout_s: float = 0.25
    command_period_s: float = 0.02
    heartbeat_period_s: float = 0.1
    stale_after_periods: float = 2.0
    transport_latency_s: float = 0.03
    stale_after_s: float | None = None
    max_wheel_speed_mps: float = 1.0
    max_wheel_accel_mps2: float = 2.0
    handshake_timeout_s: float = 1.0
    hello_retry_s: float = 0.1
    backoff_initial_s: float = 0.05
    backoff_max_s: float = 0.5
    read_timeout_s: float = 0.05
    config_key: str = "mcu.url"

    def __post_init__(self) -> None:
        for name in ("cmd_timeout_s", "command_period_s", "heartbeat_period_s", "stale_after_periods",
                     "max_wheel_speed_mps", "max_wheel_accel_mps2", "handshake_timeout_s",
                     "hello_retry_s", "backoff_initial_s", "backoff_max_s", "read_timeout_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"LinkConfig.{name} must be a finite number > 0, got {value!r}")
        if not (isinstance(self.transport_latency_s, (int, float)) and math.isfinite(self.transport_latency_s)
                and self.transport_latency_s >= 0):
            raise ValueError(f"LinkConfig.transport_latency_s must be a finite number >= 0, got {self.transport_latency_s!r}")
        if self.stale_after_s is not None and not (math.isfinite(self.stale_after_s) and self.stale_after_s > 0):
            raise ValueError(f"LinkConfig.stale_after_s must be None or a finite number > 0, got {self.stale_after_s!r}")
        if not 0.01 <= self.cmd_timeout_s <= 10.0:
            raise ValueError(f"LinkConfig.cmd_timeout_s must be within [0.01, 10] s, got {self.cmd_timeout_s!r}")
        if self.command_period_s >= self.cmd_timeout_s:
            raise ValueError(f"LinkConfig.command_period_s ({self.command_period_s}) must be shorter than "
                             f"cmd_timeout_s ({self.cmd_timeout_s}), or the MCU stops the motors between commands")

    def stale_threshold_s(self, sample_period_us: int) -> float:
        """Silence after which odometry is stale, seconds, for the MCU's sample period (microseconds).

        ``stale_after_s`` when set, else ``transport_latency_s + stale_after_periods`` periods: a
        bridge that delivers in batches leaves gaps up to its latency between reads even while
        every sample arrives, so periods alone would flag normal streaming (FTDI, 16 ms, 200 Hz).
        """
        if self.stale_after_s is not None:
            return self.stale_after_s
        return self.transport_latency_s + self.stale_after_periods * max(sample_period_us, 1) * 1e-6


class _Refused(RobotdError):
    """A port we cannot use and that retrying soon will not fix (the message says why)."""


def ramp_toward(current_mps: tuple[float, float], target_mps: tuple[float, float],
                max_change_mps: float) -> tuple[float, float]:
    """Left and right speeds moved toward their targets by at most ``max_change_mps`` each."""
    def step(now: float, goal: float) -> float:
        return now + min(max(goal - now, -max_change_mps), max_change_mps)
    return step(current_mps[0], target_mps[0]), step(current_mps[1], target_mps[1])


class AsyncioSink:
    """A thread-safe ``on_sample``/``on_event`` callback that feeds an asyncio queue in batches.

    The first item after a delivery schedules one ``call_soon_threadsafe``; every item that
    arrives before the loop runs it is delivered by that same callback, in order. At most
    ``max_items`` items wait (in the sink and in the queue together); further samples are
    dropped and counted in :attr:`dropped`, the first with a warning. :class:`LinkEvent` items
    pass that bound (they are rare, and a lost ``MCU_RESET`` would integrate a tick jump) up to
    ``EVENT_CAP_FACTOR`` times it, which only a loop that stopped running reaches; so give the
    sink an unbounded queue and let it do the bounding (with a bounded queue a full queue drops,
    and counts, whatever does not fit).

    Parameters
    ----------
    loop : asyncio.AbstractEventLoop
        The loop that owns ``queue``.
    queue : asyncio.Queue
        Where items go (``put_nowait`` on the loop's thread).
    max_items : int, optional
        Bound on waiting items; default the queue's ``maxsize``, or 1000 (5 s at 200 Hz).

    Attributes
    ----------
    dropped, delivered, wakeups : int
        Items dropped, items put into the queue, and loop wake-ups used so far.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, queue: asyncio.Queue,
                 max_items: int | None = None) -> None:
        self._loop = loop
        self._queue = queue
        self.max_items = max_items if max_items is not None else (queue.maxsize or 1000)
        if self.max_items < 1:
            raise ValueError(f"AsyncioSink.max_items must be >= 1, got {self.max_items!r}")
        self._lock = threading.Lock()
        self._pending: list[object] = []
        self.dropped = 0
        self.delivered = 0
        self.wakeups = 0

    def __call__(self, item: object) -> None:
        with self._lock:
            # qsize() from another thread is a length read of the queue's deque: a snapshot at
            # worst one batch old, which is all a bound needs.
            waiting = len(self._pending) + self._queue.qsize()
            # Events pass the bound (up to a hard cap, so a loop that died cannot grow this forever).
            if waiting >= (EVENT_CAP_FACTOR * self.max_items if isinstance(item, LinkEvent) else self.max_items):
                self._drop(1)
                return
            self._pending.append(item)
            if len(self._pending) > 1:
                return                     # a wake-up is already on its way and will take this too
        try:
            self._loop.call_soon_threadsafe(self._deliver)
        except RuntimeError:               # the loop is closed: nobody will ever take them
            with self._lock:
                self._drop(len(self._pending))
                self._pending = []

    def _deliver(self) -> None:
        with self._lock:
            items, self._pending = self._pending, []
            self.wakeups += 1
        for item in items:
            try:
                self._queue.put_nowait(item)
            except asyncio.QueueFull:
                with self._lock:
                    self._drop(1)
            else:
                self.delivered += 1

    def _drop(self, count: int) -> None:
        if not self.dropped:
            log.warning("the asyncio consumer of the MCU link is behind: dropping samples (counted)")
        self.dropped += count


def asyncio_sink(loop: asyncio.AbstractEventLoop, queue: asyncio.Queue, max_items: int | None = None) -> AsyncioSink:
    """An :class:`AsyncioSink` feeding ``queue`` on ``loop`` (see there); pass it as ``on_sample``
    and ``on_event`` of one :class:`McuLink` to keep samples and events in order."""
    return AsyncioSink(loop, queue, max_items)


class McuLink:
    """The host side of the MCU protocol over a serial port; see the module docstring.

    Parameters
    ----------
    url : str
        Anything ``serial.serial_for_url`` opens: ``/dev/ttyACM0``, a pty path, ``socket://h:p``.
    config : LinkConfig
        Rates, limits, timeouts (``robotd.config.link_config`` builds it from a robot config).
    on_sample : callable, optional
        Called with each :class:`~drivers.samples.EncoderSample` (t_s on the host monotonic clock).
    on_event : callable, optional
        Called with each :class:`LinkEvent`.
    clock : callable
        Host monotonic clock, seconds.
    """

    def __init__(self, url: str, config: LinkConfig = LinkConfig(), *,
                 on_sample: Callable[[EncoderSample], None] | None = None,
                 on_event: Callable[[LinkEvent], None] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.url = url
        self.config = config
        self._on_sample = on_sample
        self._on_event = on_event
        self._sinks = {id(cb): cb for cb in (on_sample, on_event) if isinstance(cb, AsyncioSink)}
        self._clock = clock
        self._lock = threading.RLock()         # state, targets, counters
        self._write_lock = threading.Lock()
        self._closing = threading.Event()
        self._wake_ticker = threading.Event()
        self._port: serial.SerialBase | None = None
        self._state = LinkState.DOWN
        self._reason = "not started"
        self._flags = 0
        self._mcu_hello: McuHello | None = None
        self._boot_id: int | None = None      # of the MCU's current boot, kept across reconnects
        self._mcu_sends_boot_id = False        # its answers carry one (protocol >= 1.1)
        self._decoder = protocol.Decoder()
        self._decoder_seen = dict.fromkeys(self._decoder.errors, 0)   # decoder counts already added
        self._clock_mapper = ClockMapper()
        self._order = ReportOrder()
        self._last_sample_rx_s = 0.0
        self._stale_after_s = 0.0          # set from the MCU's sample period at each handshake
        self._target_mps = (0.0, 0.0)
        self._output_mps = (0.0, 0.0)
        self._last_command_s: float | None = None
        self._command_seq = 0
        self._heartbeat_seq = 0
        self._estop = False
        self._estop_pending = False        # an e-stop change the ticker has not sent yet
        self._last_hello_sent_s = -math.inf
        self._reset_flags_cleared = False  # a Status without reset causes came after our last HostHello
        self._last_protocol_event_s: dict[str, float] = {}
        self._counters: dict[str, int] = {
            "samples": 0, "samples_lost": 0, "samples_duplicate": 0, "samples_out_of_order": 0,
            "reconnects": 0, "mcu_resets": 0, "clock_jumps": 0, "commands_sent": 0, "heartbeats_sent": 0,
            "estops_sent": 0, "mcu_rx_errors": 0, "crc": 0, "framing": 0, "oversize": 0, "unknown_type": 0, "length": 0}
        self._threads: list[threading.Thread] = []

    # ---- public API ------------------------------------------------------------------------

    def start(self) -> McuLink:
        """Start the reader and ticker threads (connecting happens on the reader)."""
        if not self._threads:
            self._threads = [threading.Thread(target=self._reader, name="mcu-link-reader", daemon=True),
                             threading.Thread(target=self._ticker, name="mcu-link-ticker", daemon=True)]
            for thread in self._threads:
                thread.start()
        return self

    def close(self) -> None:
        """Stop the threads and close the port. The MCU stops the motors by its command timeout."""
        self._closing.set()
        self._wake_ticker.set()
        for thread in self._threads:
            thread.join(timeout=5.0)
        self._threads = []
        self._close_port()

    def __enter__(self) -> McuLink:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def state(self) -> LinkState:
        """The current link state."""
        return self._state

    @property
    def reason(self) -> str:
        """Why the link is DOWN or STALE (empty otherwise)."""
        return self._reason

    @property
    def counters(self) -> dict[str, int]:
        """A snapshot of the counts: samples (delivered), samples_lost (sequence gaps),
        samples_duplicate and samples_out_of_order (dropped), reconnects, mcu_resets, clock_jumps,
        commands_sent, heartbeats_sent, estops_sent, mcu_rx_errors (Status messages in which the
        MCU reported bad frames from the host), decoder errors by kind (crc, framing,
        oversize, unknown_type, length), and sink_dropped (items an :class:`AsyncioSink` given
        as a callback dropped because its consumer was behind)."""
        with self._lock:
            counters = dict(self._counters)
        counters["sink_dropped"] = sum(sink.dropped for sink in self._sinks.values())
        return counters

    @property
    def mcu_flags(self) -> int:
        """The latest Status flags from the MCU."""
        return self._flags

    @property
    def mcu_hello(self) -> McuHello | None:
        """The MCU's answer to the latest handshake (firmware and protocol version, boot id)."""
        return self._mcu_hello

    def set_velocity(self, left_mps: float, right_mps: float) -> None:
        """Set the wheel speeds to reach; the ticker ramps toward them at the acceleration limit.

        Never blocks on the port: the ticker thread sends the commands.

        Raises
        ------
        ValueError
            On a non-finite speed (nothing is changed).
        """
        if not (math.isfinite(left_mps) and math.isfinite(right_mps)):
            raise ValueError(f"wheel speeds must be finite, got left {left_mps!r}, right {right_mps!r} m/s")
        limit = self.config.max_wheel_speed_mps
        with self._lock:
            if not self._estop:
                self._target_mps = (min(max(left_mps, -limit), limit), min(max(right_mps, -limit), limit))

    def emergency_stop(self, engaged: bool = True) -> None:
        """Engage (latched on the MCU) or release the emergency stop; release leaves speeds at zero.

        Returns at once: the ticker thread is woken and sends it (then repeats it with every
        command tick until the MCU's Status confirms it). Never blocks on the port.
        """
        with self._lock:
            self._estop = engaged
            self._target_mps = self._output_mps = (0.0, 0.0)
            self._estop_pending = True
        self._wake_ticker.set()

    # ---- reader thread ---------------------------------------------------------------------

    def _reader(self) -> None:
        backoff_s = self.config.backoff_initial_s
        reported_reason = None
        while not self._closing.is_set():
            # While a failure persists the state stays DOWN (with its reason) between attempts,
            # connecting and handshaking included, so owners see one event per change of failure.
            announce = reported_reason is None
            if announce:
                self._set_state(LinkState.CONNECTING, "")
            try:
                self._open()
                backlog = self._handshake(announce)
                backoff_s = self.config.backoff_initial_s
                reported_reason = None
                self._stream(backlog)
            except _Refused as exc:
                reason = str(exc)
                backoff_s = self.config.backoff_max_s     # waiting will not change firmware or config
            except (serial.SerialException, OSError) as exc:
                reason = self._describe_port_error(exc)
            self._close_port()
            if self._closing.is_set():
                break
            self._set_state(LinkState.DOWN, reason)
            # Quiet logs: warn once per distinct reason, then debug while it persists.
            (log.warning if reason != reported_reason else log.debug)("%s; retrying in %.2f s", reason, backoff_s)
            reported_reason = reason
            with self._lock:
                self._counters["reconnects"] += 1
            self._closing.wait(backoff_s)
            backoff_s = min(backoff_s * 2.0, self.config.backoff_max_s)

    def _describe_port_error(self, exc: Exception) -> str:
        if self._port is None:
            return f"cannot open MCU device {self.url!r} (config key {self.config.config_key}): {exc}"
        return f"lost MCU device {self.url!r} (config key {self.config.config_key}): {exc}"

    def _open(self) -> None:
        try:
            port = serial.serial_for_url(self.url, baudrate=self.config.baudrate,
                                         timeout=self.config.read_timeout_s, write_timeout=0.5)
        except ValueError as exc:        # pyserial's answer to a malformed URL or setting
            raise _Refused(f"invalid MCU device {self.url!r} (config key {self.config.config_key}): {exc}") from None
        with self._lock:
            self._port = port
            self._decoder = protocol.Decoder()
            # The clock mapping, the report order and the boot id carry over: after a replug
            # they tell whether the MCU rebooted while it was away.
            self._flags = 0
            self._mcu_hello = None
            self._decoder_seen = dict.fromkeys(self._decoder.errors, 0)
            self._last_protocol_event_s = {}

    def _close_port(self) -> None:
        # Under the write lock, so the ticker never writes to a port being closed (pyserial's
        # socket backend fails with AttributeError then).
        with self._write_lock:
            with self._lock:
                port, self._port = self._port, None
                self._output_mps = (0.0, 0.0)
                self._last_command_s = None
            if port is not None:
                try:
                    port.close()
                except (serial.SerialException, OSError):
                    pass

    def _read(self) -> tuple[list, float]:
        port = self._port
        assert port is not None          # only the reader reads, between _open and _close_port
        data = port.read(port.in_waiting or 1)
        received_s = self._clock()
        messages = self._decoder.feed(data) if data else []
        self._count_decoder_errors(received_s)
        return messages, received_s

    def _handshake(self, announce: bool) -> list[tuple[protocol.Message, float]]:
        """Shake hands; the messages read meanwhile (and after the McuHello in its read), in order."""
        if announce:
            self._set_state(LinkState.HANDSHAKING, "")
        started_s = self._clock()
        next_hello_s = started_s
        early: deque[tuple[protocol.Message, float]] = deque(maxlen=HANDSHAKE_BACKLOG)
        while not self._closing.is_set():
            now_s = self._clock()
            if now_s - started_s > self.config.handshake_timeout_s:
                raise _Refused(
                    f"MCU device {self.url!r} (config key {self.config.config_key}) did not answer the "
                    f"handshake within {self.config.handshake_timeout_s:.1f} s (is it an MCU running this firmware?)")
            if now_s >= next_hello_s:
                self._send_hello()
                next_hello_s = now_s + self.config.hello_retry_s
            messages, received_s = self._read()
            for index, message in enumerate(messages):
                if isinstance(message, McuHello):
                    self._accept_hello(message, received_s)
                    return [*early, *((later, received_s) for later in messages[index + 1:])]
                early.append((message, received_s))
        return []

    def _check_protocol(self, hello: McuHello) -> None:
        if hello.protocol_major != protocol.PROTOCOL_MAJOR:
            raise _Refused(
                f"MCU on {self.url!r} speaks protocol {hello.protocol_major}.{hello.protocol_minor} "
                f"(firmware {hello.firmware_major}.{hello.firmware_minor}.{hello.firmware_patch}); this host "
                f"speaks {protocol.PROTOCOL_MAJOR}.{protocol.PROTOCOL_MINOR}: update the firmware or robotd")

    def _accept_hello(self, hello: McuHello, received_s: float) -> None:
        self._check_protocol(hello)
        with self._lock:
            self._mcu_hello = hello
            self._mcu_sends_boot_id = hello.boot_id is not None
            self._stale_after_s = self.config.stale_threshold_s(hello.sample_period_us)
            self._last_sample_rx_s = received_s
            self._order.sample_period_us = max(hello.sample_period_us, 1)
        if hello.boot_id is not None and self._boot_id is not None and hello.boot_id != self._boot_id:
            # Rebooted while we were away: only the boot id can tell once its uptime passed the old one.
            self._mcu_reset(received_s, f"MCU rebooted while the link was down ({_boot_change(self._boot_id, hello)}): "
                                        "tick counters and timestamps restarted, re-baseline odometry",
                            reconfigure=False)
        if hello.boot_id is not None:
            self._boot_id = hello.boot_id
        boot = f", boot id {hello.boot_id:08x}" if hello.boot_id is not None else ""
        if hello.cmd_timeout_ms * 1e-3 <= self.config.command_period_s:
            log.warning("MCU on %r keeps a command timeout of %d ms, not longer than the command period "
                        "(%.0f ms): its motors will stop between commands", self.url, hello.cmd_timeout_ms,
                        self.config.command_period_s * 1e3)
        self._set_state(LinkState.UP, "", f"MCU firmware {hello.firmware_major}.{hello.firmware_minor}."
                        f"{hello.firmware_patch}, protocol {hello.protocol_major}.{hello.protocol_minor}, "
                        f"sample period {hello.sample_period_us} us, command timeout {hello.cmd_timeout_ms} ms{boot}")
        self._wake_ticker.set()

    def _stream(self, backlog: list[tuple[protocol.Message, float]]) -> None:
        for message, received_s in backlog:
            self._dispatch(message, received_s)
        while not self._closing.is_set():
            messages, received_s = self._read()
            for message in messages:
                self._dispatch(message, received_s)

    def _dispatch(self, message: protocol.Message, received_s: float) -> None:
        if isinstance(message, EncoderReport):
            self._on_report(message, received_s)
        elif isinstance(message, Status):
            self._on_status(message, received_s)
        elif isinstance(message, McuHello):
            self._on_hello_while_up(message, received_s)

    def _on_report(self, report: EncoderReport, received_s: float) -> None:
        order, gap = self._order.classify(report.seq, report.mcu_time_us)
        if order in (Order.DUPLICATE, Order.OUT_OF_ORDER):
            # Repeated or late: delivering it would repeat a time stamp or step time backwards.
            with self._lock:
                self._counters[f"samples_{order.value}"] += 1
            return
        if order is Order.RESTART:
            self._mcu_reset(received_s, f"MCU sequence restarted (seq {self._order.newest_seq} -> {report.seq}) "
                                        "while its clock ran on: MCU reset, re-baseline odometry")
            gap = None
        mapped = self._clock_mapper.update(report.mcu_time_us, received_s)
        if mapped.reset:
            if gap != 0:
                # The boot Hello was lost (or taken for an answer): the timestamps tell.
                self._mcu_reset(received_s, f"MCU timestamps and sequence restarted (seq {self._order.newest_seq} -> "
                                            f"{report.seq}): MCU reset, re-baseline odometry")
                mapped = self._clock_mapper.update(report.mcu_time_us, received_s)
            else:
                with self._lock:
                    self._counters["clock_jumps"] += 1
                self._emit(LinkEventKind.CLOCK_JUMP, received_s,
                           f"MCU clock jumped at seq {report.seq}; clock mapping restarted")
        elif gap:
            with self._lock:
                self._counters["samples_lost"] += gap
            self._announce_long_gap(gap, report, received_s)
        self._order.accept(report.seq, report.mcu_time_us)
        with self._lock:
            self._counters["samples"] += 1
            self._last_sample_rx_s = received_s
        if self._state is LinkState.STALE:
            self._set_state(LinkState.UP, "", "encoder samples resumed")
        if self._on_sample is not None:
            self._call(self._on_sample, EncoderSample(mapped.host_s, report.left_ticks, report.right_ticks,
                                                      report.seq, report.mcu_time_us, received_s))

    def _announce_long_gap(self, gap: int, report: EncoderReport, received_s: float) -> None:
        """A SAMPLES_LOST event before the report after a gap longer than the stale allowance.

        The reports were lost on the way (a full transmit buffer while this host stalled, a
        congested bridge) while the link never saw a silence long enough to call it STALE, so no
        ``link_up`` tells odometry to bridge the gap. The tick counters ran on: the increment to this
        report is the wheels' real travel, which the filter must integrate instead of refusing the
        long step as a clock glitch (a turn in place would lose its angle).
        """
        step_s = ((report.mcu_time_us - self._order.newest_time_us) % MCU_CLOCK_MODULUS) / 1e6
        if step_s > self._stale_after_s:
            self._emit(LinkEventKind.SAMPLES_LOST, received_s,
                       f"{gap} encoder report(s) lost over {step_s:.3f} s of MCU time (seq {self._order.newest_seq} -> "
                       f"{report.seq}): odometry bridges the gap")

    def _on_status(self, status: Status, received_s: float) -> None:
        if status.flags & RESET_FLAGS:
            if self._reset_flags_cleared:
                # Our HostHello cleared them and no HostHello went out since: only a boot sets them.
                causes = ", ".join(protocol.flag_names(status.flags & RESET_FLAGS))
                self._mcu_reset(received_s, f"MCU reports a reset cause again ({causes}): it rebooted, tick "
                                            "counters and timestamps restarted, re-baseline odometry")
        else:
            self._reset_flags_cleared = True
        if status.flags & FLAG_RX_ERRORS:
            with self._lock:
                self._counters["mcu_rx_errors"] += 1
        changed = status.flags ^ self._flags
        stopped = status.flags & changed & (FLAG_MOTOR_TIMEOUT | FLAG_MOTOR_FAULT)
        self._flags = status.flags
        if stopped:
            with self._lock:
                self._output_mps = (0.0, 0.0)   # the MCU stopped the motors: ramp up from rest
        # RX_ERRORS comes and goes with each Status after a bad frame: counted, not an event each time.
        if changed & ~FLAG_RX_ERRORS:
            names = ", ".join(protocol.flag_names(status.flags & ~FLAG_RX_ERRORS)) or "none"
            self._emit(LinkEventKind.MCU_STATUS, received_s, f"MCU status flags: {names}")

    def _on_hello_while_up(self, hello: McuHello, received_s: float) -> None:
        # Firmware reflashed with another protocol major and rebooted without re-enumerating.
        self._check_protocol(hello)
        if hello.boot_id is not None:
            # An answer to our HostHello: it names the boot, so a reboot cannot hide behind it.
            with self._lock:
                self._mcu_hello = hello
                self._mcu_sends_boot_id = True    # also when the handshake took its boot McuHello
            if self._boot_id is not None and hello.boot_id != self._boot_id:
                self._mcu_reset(received_s, f"MCU rebooted ({_boot_change(self._boot_id, hello)}): tick counters "
                                            "and timestamps restarted, re-baseline odometry")
            self._boot_id = hello.boot_id
        elif self._mcu_sends_boot_id:
            # Its answers carry a boot id; the McuHello without one is the boot announcement.
            self._mcu_reset(received_s, "MCU announced a reboot: tick counters and timestamps restart, "
                                        "re-baseline odometry")
        elif received_s - self._last_hello_sent_s > self.config.handshake_timeout_s:
            # Protocol 1.0 firmware: the MCU answers every HostHello, and the handshake may have sent
            # several; a Hello long after our last one is the firmware booting.
            self._mcu_reset(received_s, "MCU announced a reboot: tick counters and timestamps restart, "
                                        "re-baseline odometry")

    def _mcu_reset(self, t_s: float, message: str, reconfigure: bool = True) -> None:
        with self._lock:
            self._counters["mcu_resets"] += 1
            self._clock_mapper = ClockMapper()
            self._order.restart()
            self._boot_id = None                # the next answer to a HostHello names the new boot
            self._output_mps = (0.0, 0.0)       # the rebooted MCU is at rest: ramp from zero
        self._emit(LinkEventKind.MCU_RESET, t_s, message)
        if reconfigure:
            self._send_hello()                  # the rebooted firmware needs its command timeout again

    def _count_decoder_errors(self, t_s: float) -> None:
        for kind, count in self._decoder.errors.items():
            new_errors = count - self._decoder_seen[kind]
            if not new_errors:
                continue
            self._decoder_seen[kind] = count
            with self._lock:
                self._counters[kind] += new_errors
            if kind in ("unknown_type", "length"):
                # Version skew, not line noise: say so once per connection and kind (it persists),
                # then as a reminder at most once every PROTOCOL_EVENT_REPEAT_S.
                last_s = self._last_protocol_event_s.get(kind, -math.inf)
                if t_s - last_s >= PROTOCOL_EVENT_REPEAT_S:
                    self._last_protocol_event_s[kind] = t_s
                    self._emit(LinkEventKind.PROTOCOL_ERROR, t_s,
                               f"MCU sent a frame this host cannot use ({self._decoder.last_errors[kind]}); "
                               f"ignored and counted: is the firmware newer than robotd?")

    # ---- ticker thread ---------------------------------------------------------------------

    def _ticker(self) -> None:
        next_command_s = self._clock()
        next_heartbeat_s = next_command_s
        while not self._closing.is_set():
            # Cleared before the flags are read, so a wake-up during this pass is never lost.
            self._wake_ticker.clear()
            now_s = self._clock()
            with self._lock:
                state = self._state
                stale_at_s = self._last_sample_rx_s + self._stale_after_s
                estop_pending, self._estop_pending = self._estop_pending, False
            if estop_pending:
                self._send_estop()
            if state is LinkState.UP and now_s >= stale_at_s:
                self._mark_stale_if_quiet(now_s)
            if state in (LinkState.UP, LinkState.STALE):
                if now_s >= next_command_s:
                    self._send_command(now_s)
                    next_command_s = max(next_command_s + self.config.command_period_s, now_s)
                if now_s >= next_heartbeat_s:
                    self._heartbeat_seq = (self._heartbeat_seq + 1) & 0xFFFF
                    if self._send(Heartbeat(self._heartbeat_seq)):
                        with self._lock:
                            self._counters["heartbeats_sent"] += 1
                    next_heartbeat_s = now_s + self.config.heartbeat_period_s
                wake_s = min(next_command_s, next_heartbeat_s)
                if state is LinkState.UP:
                    wake_s = min(wake_s, stale_at_s)
            else:
                wake_s = now_s + self.config.command_period_s
            self._wake_ticker.wait(max(0.0, wake_s - self._clock()))

    def _send_estop(self) -> None:
        # The MCU honours EmergencyStop in any state, so it goes out whenever a port is open.
        with self._lock:
            engaged = self._estop
        if self._send(EmergencyStop(1 if engaged else 0)):
            with self._lock:
                self._counters["estops_sent"] += 1

    def _send_command(self, now_s: float) -> None:
        messages: list[protocol.Message] = []
        with self._lock:
            if self._estop:
                if not self._flags & FLAG_ESTOP:      # resend until the MCU reports it latched
                    messages.append(EmergencyStop(1))
            else:
                if self._flags & FLAG_ESTOP:          # released here, still latched on the MCU
                    messages.append(EmergencyStop(0))
                dt_s = self.config.command_period_s if self._last_command_s is None else now_s - self._last_command_s
                self._output_mps = ramp_toward(self._output_mps, self._target_mps,
                                               self.config.max_wheel_accel_mps2 * dt_s)
                self._command_seq = (self._command_seq + 1) & 0xFFFF
                messages.append(VelocityCommand(self._command_seq, *self._output_mps))
            self._last_command_s = now_s
        for message in messages:
            if self._send(message):
                counter = "commands_sent" if isinstance(message, VelocityCommand) else "estops_sent"
                with self._lock:
                    self._counters[counter] += 1

    # ---- shared helpers --------------------------------------------------------------------

    def _send_hello(self) -> None:
        self._last_hello_sent_s = self._clock()
        self._reset_flags_cleared = False      # until the MCU's next Status shows them cleared
        # The leading delimiter ends any partial frame the MCU may hold from before.
        self._send(HostHello(protocol.PROTOCOL_MAJOR, protocol.PROTOCOL_MINOR,
                             round(self.config.cmd_timeout_s * 1000)), delimiter=True)

    def _send(self, message: protocol.Message, delimiter: bool = False) -> bool:
        """Write one message; False when there is no port or the write failed (the reader reconnects)."""
        data = b"\x00" + protocol.encode(message) if delimiter else protocol.encode(message)
        try:
            with self._write_lock:
                if self._port is None:
                    return False
                self._port.write(data)
        except (serial.SerialException, OSError) as exc:
            log.debug("write to %s failed: %s", self.url, exc)
            return False
        return True

    def _set_state(self, state: LinkState, reason: str, message: str = "") -> None:
        with self._lock:
            if state is self._state and reason == self._reason:
                return
            self._state, self._reason = state, reason
        self._emit(LinkEventKind.STATE, self._clock(), message or reason or state.value)

    def _mark_stale_if_quiet(self, now_s: float) -> None:
        # Checked and changed under the lock, so a sample arriving meanwhile is never overruled.
        with self._lock:
            quiet_s = now_s - self._last_sample_rx_s
            if self._state is not LinkState.UP or quiet_s < self._stale_after_s:
                return
            self._state, self._reason = LinkState.STALE, f"no encoder sample for {quiet_s:.3f} s"
        self._emit(LinkEventKind.STATE, now_s, self._reason)

    def _emit(self, kind: LinkEventKind, t_s: float, message: str) -> None:
        if kind is not LinkEventKind.STATE:
            log.info("%s: %s", kind, message)
        if self._on_event is not None:
            self._call(self._on_event, LinkEvent(t_s, kind, self._state, message, self._flags))

    def _call(self, callback: Callable, item: object) -> None:
        try:
            callback(item)
        except Exception:       # a consumer's bug must not kill the serial path
            log.exception("link callback %r failed on %r", callback, item)


def _boot_change(old_boot_id: int, hello: McuHello) -> str:
    """'boot id OLD -> NEW, reset cause: ...' for an event message."""
    causes = ", ".join(protocol.flag_names(hello.reset_cause or 0)) or "not reported"
    return f"boot id {old_boot_id:08x} -> {hello.boot_id:08x}, reset cause: {causes}"
