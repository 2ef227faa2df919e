"""The daemon: one asyncio loop owns the Estimator, the navigator, the safety arbiter and the API.

Threads feed the loop and never wait on it: the MCU link's reader (encoder samples and link events
through ``asyncio_sink``), the camera's capture thread, the vision worker (one thread, newest frame
wins), the recorder's writer. On the loop, nothing waits on vision, the disk or a subscriber:
encoder samples are fused and published as they arrive, and each batch's newest fused pose drives
the running goal (the localisation guard first, then the navigator, whose command goes to the
safety arbiter as the goal source); commands are answered from memory, the safety tick runs at
:data:`TICK_HZ`. Start-up order: recorder, API, warm-up (every kernel of the pipeline and the
filter compiles or loads, :mod:`robotd.warm_up`; the filter's only with ``vision.enabled`` false),
link and camera, READY; shutdown reverses it after commanding the wheels to zero.
"""

from __future__ import annotations

import asyncio
import logging
import math
import secrets
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from robotd import factory, records
from robotd.config import RobotConfig
from robotd.drivers.mcu.link import LinkEvent, LinkEventKind, LinkState, asyncio_sink
from robotd.drivers.samples import EncoderSample
from robotd.fusion.estimator import EncoderRun
from robotd.localiser import SET_POSE_KEYS, Localiser
from robotd.messages import decision_reason, guard_vision, pose_bodies, vision_message
from robotd.metrics import CpuShare, Latency, Rates
from robotd.navigation.guard import LocalisationGuard
from robotd.navigation.navigator import Navigator, NavParams
from robotd.navigation.tasks import GoalLimits, GoalRejected, parse_goal
from robotd.recorder import Recorder
from robotd.safety import MotionRefused, Safety, StopCause
from robotd.sdnotify import Notifier
from robotd.server import ApiServer
from robotd.simchild import SimTruth, follow_truth
from robotd.vision.jit import compiled_signatures, new_kernels
from robotd.vision_worker import VisionWorker
from robotd.warm_up import warm_up
from robotd.wire import Request, RequestError

if TYPE_CHECKING:
    from robotd.drivers.camera.capture import Camera, CameraStatus
    from robotd.drivers.samples import Frame
    from robotd.vision.pipeline import Prior, VisionMeasurement, VisionPipeline

log = logging.getLogger(__name__)

TICK_HZ = 50.0
"""Safety tick: TTL, health and limits are applied, and wheel speeds sent, this often."""
STARTUP_TIMEOUT_S = 30.0
"""READY without a link that is up and a camera that delivers after this long (degraded STATUS)."""
ODOMETRY_ONLY_AFTER_S = 2.0
"""Status says "odometry only" when no visual update was applied for this long."""
WARM_UP_EXTEND_S = 30.0
"""While vision warms up, systemd's start timeout is pushed this far (plus the READY wait) ahead, every half of it."""
SINK_MAX_ITEMS = 2000
"""Encoder samples waiting for the loop beyond which the link's sink drops them (10 s at 200 Hz)."""
SHUTDOWN_ZERO_S = 0.2
"""At shutdown, the link gets this long to send the zero command before it closes."""


class Daemon:
    """Everything ``robotd`` runs, wired on one loop.

    Parameters
    ----------
    config : RobotConfig
    mcu_url, camera_source : str
        Where the drivers connect (the config's, or the simulator's under ``--sim``).
    sim : bool
        Bind the API on free loopback ports.
    notifier : Notifier
        sd_notify (a no-op outside systemd).
    print_line : callable (str) -> None
        Where the ``key: value`` and ``ready`` lines go (stdout).
    truth : SimTruth, optional
        Under ``--sim``: the simulator's truth stream (recorded, its events published) and true
        odometry scales (in the recording's header).
    """

    def __init__(self, config: RobotConfig, mcu_url: str, camera_source: str, *, sim: bool,
                 notifier: Notifier, print_line: Callable[[str], None], truth: SimTruth | None = None) -> None:
        self.config = config
        self.mcu_url, self.camera_source, self.sim = mcu_url, camera_source, sim
        self.truth = truth
        self.notifier = notifier
        self.print_line = print_line
        self.localiser: Localiser = factory.build_localiser(config)
        self.safety = Safety(config.safety, config.robot.wheel_base_m)
        self.goal_limits = GoalLimits.from_config(config)
        self.navigator = Navigator(NavParams.from_config(config))
        self.guard = LocalisationGuard(config.safety.max_lateral_std_m, math.radians(config.safety.max_yaw_std_deg),
                                       config.safety.max_blind_distance_m, config.navigation.max_vision_rejections,
                                       config.vision.enabled)
        self._last_accepted_exposure_s = -math.inf      # of the newest image the filter accepted
        self.camera: Camera | None = None
        self.vision: VisionWorker | None = None
        self.recorder: Recorder | None = None
        self.recording_error: str | None = None
        self.server = ApiServer(config.api, self._handlers(), sim=sim)
        self.stopping = asyncio.Event()
        self.ready = False
        self._started_s = time.monotonic()
        self._rates = Rates(self._started_s)
        self._latency = Latency()
        self._cpu = CpuShare()
        self._period_figures: dict[str, Any] = {"rates": None, "cpu_percent": None}
        self._counters: dict[str, int] = {"encoder_samples": 0, "poses": 0, "frames_taken": 0, "frames_recorded": 0,
                                          "vision_results": 0, "vision_accepted": 0, "vision_rejected": 0}
        self._last_sample_handled_s = -math.inf
        self._last_vision_applied_s = -math.inf
        self._last_tick_s = time.monotonic()
        self._camera_status: Any = None
        self._vision_reasons: dict[str, int] = {}
        self._sent_wheels = (math.nan, math.nan)
        self._command_seq = 0
        self._pose_offset = 0
        self._warm_kernels: dict[str, int] = {}     # compiled_signatures() after the warm-up

    # ---- life cycle ---------------------------------------------------------------------------
    async def run(self) -> int:
        """Start everything, run until :attr:`stopping` is set, shut down; the exit status."""
        loop = asyncio.get_running_loop()
        self._start_recorder(loop)
        pub, cmd = await self.server.start()
        self.print_line(f"api.pub: {pub}")
        self.print_line(f"api.cmd: {cmd}")
        tasks = [asyncio.create_task(self.server.serve(), name="api")]
        if self.truth is not None:
            tasks.append(asyncio.create_task(follow_truth(self.truth.endpoint, self._record_truth, self.event),
                                             name="truth"))
        # one sink for samples and events keeps them in the link's order (a reset before the samples after it)
        items: asyncio.Queue[EncoderSample | LinkEvent] = asyncio.Queue()
        self._sink = asyncio_sink(loop, items, max_items=SINK_MAX_ITEMS)
        self.link = factory.build_link(self.config, self._sink, self._sink, url=self.mcu_url)
        pipeline = factory.build_pipeline(self.config) if self.config.vision.enabled else None
        if pipeline is not None:
            self.camera = factory.build_camera(self.config, self._camera_status_from_thread(loop),
                                               source=self.camera_source)
            self.vision = VisionWorker(loop, self.camera, pipeline, self._take_frame, self._on_vision)
        else:
            log.info("vision off (vision.enabled false): no camera, odometry only")
        warm_s = await self._warm_up(loop, pipeline)
        log.info("%s warmed up in %.1f s", "vision and filter" if pipeline is not None else "filter", warm_s)
        self._warm_kernels = compiled_signatures()
        self.link.start()
        if self.camera is not None and self.vision is not None:
            self.camera.start()
            self.vision.start()
        tasks += [asyncio.create_task(self._link_task(items), name="link"),
                  asyncio.create_task(self._tick_task(), name="safety"),
                  asyncio.create_task(self._status_task(), name="status"),
                  asyncio.create_task(self._watchdog_task(), name="watchdog"),
                  asyncio.create_task(self._ready_task(), name="ready")]
        await self.stopping.wait()
        await self._shutdown(tasks)
        return 0

    async def _warm_up(self, loop: asyncio.AbstractEventLoop, pipeline: VisionPipeline | None) -> float:
        """Run :func:`robotd.warm_up.warm_up` off the loop; while it compiles (minutes on a slow CPU
        with a cold cache), keep systemd's start timeout ahead of it."""
        self.notifier.status("warming up (compiling or loading kernels)")
        warming = loop.run_in_executor(None, warm_up, pipeline, self.config.fusion)
        while True:
            self.notifier.extend_timeout(WARM_UP_EXTEND_S + STARTUP_TIMEOUT_S)
            done, _ = await asyncio.wait({warming}, timeout=WARM_UP_EXTEND_S / 2.0)
            if done:
                return warming.result()

    def _start_recorder(self, loop: asyncio.AbstractEventLoop) -> None:
        if self.config.log.directory is None:
            return

        def failed(reason: str) -> None:     # on the recorder's thread
            loop.call_soon_threadsafe(self._recording_failed, reason)
        params = None if self.truth is None else self.truth.params
        metadata = {} if params is None else {"truth_params": params}
        self.recorder = Recorder(self.config.log, self.config.to_dict(), failed, metadata).start()

    def _record_truth(self, topic: str, t_host_s: float, body: dict, t_sensor_s: float) -> None:
        if self.recorder is not None:
            self.recorder.record(topic, t_host_s, body, t_sensor_s)

    def _recording_failed(self, reason: str) -> None:
        self.recording_error = reason
        self.event("recording_stopped", reason)

    async def _ready_task(self) -> None:
        """READY=1 when the link is up and the camera (with vision on) delivered, or after the start-up
        timeout (degraded)."""
        deadline_s = time.monotonic() + STARTUP_TIMEOUT_S
        while time.monotonic() < deadline_s:
            if (self.link.state is LinkState.UP and self._counters["encoder_samples"] > 0
                    and (self.camera is None or self._counters["frames_taken"] > 0)):
                break
            await asyncio.sleep(0.05)
        await asyncio.sleep(2.0 / TICK_HZ)       # a safety tick has seen the link up
        self.ready = True
        summary = self.summary()
        self.notifier.ready(summary)
        self.print_line("ready")
        log.info("ready: %s", summary)

    async def _shutdown(self, tasks: list[asyncio.Task]) -> None:
        now_s = time.monotonic()
        self.notifier.stopping()
        self.safety.shutdown(now_s)
        self._command_now(now_s)
        await asyncio.sleep(SHUTDOWN_ZERO_S)      # the link's ticker sends the zero command meanwhile
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await self.server.close()
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, self._stop_threads)
        log.info("stopped")

    def _stop_threads(self) -> None:
        if self.vision is not None and self.camera is not None:
            self.vision.stop()
            self.camera.stop()
        self.link.close()
        if self.recorder is not None:
            self.recorder.close()

    # ---- encoder samples and link events -------------------------------------------------------
    async def _link_task(self, items: asyncio.Queue[EncoderSample | LinkEvent]) -> None:
        """Everything the link delivered so far, in its order: runs of samples between events."""
        while True:
            batch: list[EncoderSample] = []
            item = await items.get()
            while True:
                if isinstance(item, LinkEvent):
                    if batch:
                        self._on_samples(batch)
                        batch = []
                    self._on_link_event(item)
                else:
                    batch.append(item)
                if items.empty():
                    break
                item = items.get_nowait()
            if batch:
                self._on_samples(batch)

    def _on_samples(self, batch: list[EncoderSample]) -> None:
        """Fuse a batch of encoder samples, record them and their estimates, publish the poses."""
        now_s = time.monotonic()
        self._last_sample_handled_s = now_s
        self._counters["encoder_samples"] += len(batch)
        self._rates.add("encoder", len(batch))
        times = [sample.t_s for sample in batch]
        run = self.localiser.add_encoders(times, [s.left_ticks for s in batch], [s.right_ticks for s in batch])
        every_n = self.config.api.pose_decimation
        for pose, odom in pose_bodies(run, every_n, self._pose_offset):     # subscribers first, the disk after
            self.server.publish("pose", pose)
            self.server.publish("odom", odom)
            self._latency.add(time.monotonic() - pose["t_s"])
        self._pose_offset = (self._pose_offset + len(run)) % every_n
        self._counters["poses"] += len(run)
        if self.recorder is not None:
            self._record_samples(self.recorder, batch, run, now_s)
        if len(run):
            self._drive_goal(run, now_s)

    # ---- goals ------------------------------------------------------------------------------------
    def _drive_goal(self, run: EncoderRun, now_s: float) -> None:
        """The guard, then the navigator, on the run's newest fused pose; the command to Safety.

        The guard sees every pose (it accumulates the distance driven blind); a problem while a goal
        drives stops the robot and fails the goal with that cause (through the stop's event).
        """
        x_m, y_m, yaw_rad = run.state[-1, :3].tolist()
        cov3 = run.cov[-1, :3, :3]
        self.guard.on_pose(x_m, y_m, cov3)
        if not self.navigator.active:
            return
        problem = self.guard.problem()
        if problem is not None:
            self.safety.stop_goal(now_s, StopCause(problem[0]), problem[1])
            self._command_now(now_s)
            return
        command = self.navigator.update(now_s, (x_m, y_m, yaw_rad), cov3, self._last_accepted_exposure_s)
        if command is not None and self.navigator.active:
            self.safety.goal_command(*command)
        else:           # reached, or failed by the navigator itself (stalled): the wheels go to zero
            self.safety.end_goal()
        self._publish_goal_events()

    def _publish_goal_events(self) -> None:
        for goal_event in self.navigator.take_events():
            self.event(goal_event.kind, goal_event.detail, goal_id=goal_event.goal_id, **goal_event.fields)

    @staticmethod
    def _record_samples(recorder: Recorder, batch: list[EncoderSample], run: EncoderRun, now_s: float) -> None:
        """The encoder records of a batch, then the pose and odom records of its accepted samples."""
        for sample in batch:
            recorder.record("encoder", _received(sample.t_received_s, now_s),
                            records.encoder_body(sample.left_ticks, sample.right_ticks, sample.seq,
                                                 sample.mcu_time_us), sample.t_s)
        states, covs, odoms = run.state.tolist(), run.cov.tolist(), run.odom_pose.tolist()
        for k, t_s in enumerate(run.t_s.tolist()):
            recorder.record("pose", now_s, records.state_pose_body(states[k], covs[k]), t_s)
            recorder.record("odom", now_s, records.planar_pose_body(*odoms[k]), t_s)

    def _on_link_event(self, event: LinkEvent) -> None:
        """Publish and record a link event; those that act on odometry (MCU reset, link back) act."""
        kind = f"link_{event.state.value}" if event.kind is LinkEventKind.STATE else str(event.kind)
        self.event(kind, event.message)
        self.localiser.apply_event(kind, {})

    # ---- camera and vision ----------------------------------------------------------------------
    def _camera_status_from_thread(self, loop: asyncio.AbstractEventLoop) -> Callable[[CameraStatus], None]:
        def on_status(status: CameraStatus) -> None:
            loop.call_soon_threadsafe(self._on_camera_status, status)
        return on_status

    def _on_camera_status(self, status: CameraStatus) -> None:
        self._camera_status = status
        self.event(f"camera_{status.state.value}", status.reason or status.state.value)

    def _take_frame(self, frame: Frame) -> Prior:
        """On the loop, for the vision worker: record the frame (every Nth) and return its prior."""
        self._counters["frames_taken"] += 1
        self._rates.add("frame")
        every_n = self.config.log.frames_every_n
        if self.recorder is not None and every_n and (self._counters["frames_taken"] - 1) % every_n == 0:
            self.recorder.record_frame(_received(frame.t_received_s, time.monotonic()), frame.t_capture_s,
                                       frame.image, frame.seq)
            self._counters["frames_recorded"] += 1
        return self.localiser.prior(frame.t_capture_s)

    def _on_vision(self, measurement: VisionMeasurement) -> None:
        """On the loop: apply a measurement at its exposure time, record it as applied, publish it."""
        now_s = time.monotonic()
        decision = self.localiser.apply_measurement(measurement)
        self._counters["vision_results"] += 1
        self._rates.add("vision")
        self.guard.on_vision(guard_vision(decision))
        if decision is not None and decision.accepted:
            self._counters["vision_accepted"] += 1
            self._last_vision_applied_s = now_s
            self._last_accepted_exposure_s = max(self._last_accepted_exposure_s, measurement.t_capture_s)
        else:
            self._counters["vision_rejected"] += 1
            reason = decision_reason(measurement, decision).split(":")[0]   # counted by kind, not detail
            self._vision_reasons[reason] = self._vision_reasons.get(reason, 0) + 1
        if self.recorder is not None:
            self.recorder.record("vision", now_s, records.vision_body(measurement, decision), measurement.t_capture_s)
        self.server.publish("vision", vision_message(measurement, decision, now_s))

    # ---- safety, status, watchdog ---------------------------------------------------------------
    async def _tick_task(self) -> None:
        period_s = 1.0 / TICK_HZ
        while True:
            now_s = time.monotonic()
            self._last_tick_s = now_s
            link_problem = None
            # a STALE link is judged by safety.odometry_stale_s below: the link's own few-period
            # threshold is for its status, too tight to stop the robot on a loaded host
            if self.link.state not in (LinkState.UP, LinkState.STALE):
                link_problem = f"MCU link {self.link.state.value}" + (f": {self.link.reason}" if self.link.reason else "")
            quiet_s = now_s - self._last_sample_handled_s
            odometry_problem = None
            if quiet_s > self.config.safety.odometry_stale_s:
                odometry_problem = ("odometry stale: " + (f"no encoder sample for {quiet_s:.2f} s" if math.isfinite(quiet_s)
                                                          else "no encoder sample yet"))
            self.safety.set_health(now_s, link_problem, odometry_problem)
            self._command_now(now_s)
            await asyncio.sleep(period_s)

    def _send_wheels(self, wheels: tuple[float, float], now_s: float) -> None:
        if wheels == self._sent_wheels:
            return
        self._sent_wheels = wheels
        self.link.set_velocity(*wheels)
        self._command_seq += 1
        if self.recorder is not None:
            self.recorder.record("command", now_s, records.command_body(*wheels, self._command_seq))

    def _command_now(self, now_s: float) -> None:
        """Send the wheels what Safety commands now, and publish the stops (and goal ends) that made."""
        self._send_wheels(self.safety.tick(now_s), now_s)
        self._publish_stop_events()

    def _publish_stop_events(self) -> None:
        """Each stop as an event; a stop ends the running goal: it fails with the stop's cause."""
        for stop in self.safety.take_events():
            self.event("safety_stop", stop.detail, cause=stop.cause.value)
            self.navigator.fail(stop.t_s, stop.cause.value, stop.detail)
        self._publish_goal_events()

    def event(self, kind: str, detail: str, **fields: Any) -> None:
        """Publish an ``event`` and record it (stop causes, link and camera changes, errors)."""
        now_s = time.monotonic()
        # progress comes at 1-2 Hz for as long as a goal runs: the journal gets it at debug level
        log.log(logging.DEBUG if kind == "goal_progress" else logging.INFO, "event %s: %s", kind, detail)
        self.server.publish("event", {"t_s": now_s, "kind": kind, "detail": detail, **fields})
        if self.recorder is not None:
            self.recorder.record("event", now_s, records.event_body(kind, detail, **fields))

    async def _status_task(self) -> None:
        period_s = 1.0 / self.config.api.status_rate_hz
        while True:
            await asyncio.sleep(period_s)
            # rates and CPU over the status period, the same figures for every status until the next
            self._period_figures = {"rates": self._rates.take(time.monotonic(), ("encoder", "frame", "vision")),
                                    "cpu_percent": self._cpu.take()}
            body = self.status()
            self.server.publish("status", body)
            self.notifier.status(self.summary())
            self._report_late_kernels()

    def _report_late_kernels(self) -> None:
        """Log each kernel that compiled or loaded after the warm-up, once: the warm-up missed its path,
        and on a cold cache its first call held vision (and the loop) for seconds."""
        late = new_kernels(self._warm_kernels)
        if late:
            log.warning("kernel(s) compiled or loaded after the warm-up (robotd.warm_up does not reach "
                        "them): %s", ", ".join(late))
            self._warm_kernels = compiled_signatures()

    async def _watchdog_task(self) -> None:
        interval_s = self.notifier.watchdog_interval_s
        if interval_s is None:
            return
        while True:
            await asyncio.sleep(interval_s / 2.0)
            if self.healthy():
                self.notifier.watchdog()

    def healthy(self) -> bool:
        """The loop runs its tick, and (with the link up) encoder samples are handled within the bound."""
        now_s = time.monotonic()
        bound_s = self.config.safety.health_bound_s
        if now_s - self._last_tick_s > bound_s:
            return False
        return self.link.state is not LinkState.UP or now_s - self._last_sample_handled_s <= bound_s

    def summary(self) -> str:
        """One line for systemd's STATUS= and the journal."""
        link = self.link.state.value
        if self.camera is None:
            sensing = "vision off (odometry only)"
        else:
            camera = "unknown" if self._camera_status is None else self._camera_status.state.value
            odometry_only = time.monotonic() - self._last_vision_applied_s > ODOMETRY_ONLY_AFTER_S
            sensing = f"camera {camera}, {'odometry only' if odometry_only else 'fusing vision'}"
        state = self.safety.status(time.monotonic())
        doing = state["doing"]
        goal = self.navigator.status()
        if doing == "goal" and goal["state"] == "running":
            doing = (f"driving goal {goal['goal_id']} (task {goal['task_index'] + 1}/{goal['tasks']}: "
                     f"{goal['task']['task']})")
        return (f"link {link}, {sensing}, {doing}"
                + (f" ({state['stopped_because']})" if state["stopped_because"] else "")
                + (f"; recording stopped: {self.recording_error}" if self.recording_error else ""))

    def status(self) -> dict:
        """The ``status`` body (published at ``api.status_rate_hz`` and answered to ``status``)."""
        now_s = time.monotonic()
        camera = self._camera_status
        camera_reason = camera.reason if camera is not None else (
            "vision.enabled is false" if self.camera is None else None)
        return {
            "t_s": now_s, "ready": self.ready, "uptime_s": round(now_s - self._started_s, 3),
            "summary": self.summary(),
            "link": {"state": self.link.state.value, "reason": self.link.reason, "counters": self.link.counters},
            "camera": {"state": None if camera is None else camera.state.value, "reason": camera_reason,
                       "counters": {} if self.camera is None else self.camera.counters},
            "vision": {"enabled": self.vision is not None,
                       "odometry_only": now_s - self._last_vision_applied_s > ODOMETRY_ONLY_AFTER_S,
                       "last_applied_age_s": _age(now_s, self._last_vision_applied_s),
                       "rejected_by_reason": dict(self._vision_reasons),
                       "measured": 0 if self.vision is None else self.vision.measured},
            **self._period_figures,
            "latency": self._latency.percentiles_ms(),
            "estimator": self.localiser.estimator.counters,
            "counters": {**self._counters, "sink_drops": self._sink.dropped},
            "safety": self.safety.status(now_s),
            "goal": self.navigator.status(),
            "recording": None if self.recorder is None else self.recorder.status(),
            "api": self.server.counters(),
        }

    # ---- requests ---------------------------------------------------------------------------
    def _handlers(self) -> dict[str, Callable[[Request], Any]]:
        return {"status": self._status_request, "velocity": self._velocity, "stop": self._stop,
                "estop": self._estop, "set_pose": self._set_pose, "config": self._config,
                "goal": self._goal, "cancel": self._cancel}

    async def _status_request(self, request: Request) -> dict:
        return self.status()

    def _refuse(self, cmd: str, reason: str) -> RequestError:
        """A motion command refused: the event, and the error for the reply (raise it)."""
        self.event("command_rejected", reason, cmd=cmd)
        return RequestError(reason)

    async def _velocity(self, request: Request) -> dict:
        args = request.args
        now_s = time.monotonic()
        try:
            result = self.safety.velocity(request.client, args["linear_mps"], args["angular_radps"], args["ttl_s"], now_s)
        except MotionRefused as exc:
            raise self._refuse("velocity", str(exc)) from None
        if self.navigator.preempt(now_s, f"teleop client {request.client.hex()}"):     # teleop wins
            self._publish_goal_events()
        return result

    async def _goal(self, request: Request) -> dict:
        """Start a goal (one task or a mission) unless it cannot be done now; it preempts a running one."""
        now_s = time.monotonic()
        try:
            tasks = parse_goal(request.args, self.goal_limits)
        except GoalRejected as exc:
            raise self._refuse("goal", str(exc)) from None
        refusal = self.safety.goal_refusal(now_s)
        problem = self.guard.problem() if refusal is None else None
        if problem is not None:
            refusal = f"not localised: {problem[1]} ({problem[0]})"
        if refusal is not None:
            raise self._refuse("goal", refusal)
        goal_id = secrets.token_hex(3)
        self.navigator.start(goal_id, tasks, now_s)
        self.safety.start_goal()
        self._publish_goal_events()
        return {"goal_id": goal_id, "tasks": len(tasks)}

    async def _cancel(self, request: Request) -> dict:
        """Cancel the running goal (``goal_id``, when given, must name it); the wheels go to zero."""
        now_s = time.monotonic()
        goal = self.navigator.status()
        running = goal["goal_id"] if goal["state"] == "running" else None
        wanted = request.args.get("goal_id")
        if running is None or (wanted is not None and wanted != running):
            last = goal.get("last") or {}
            ended = f" (goal {last['goal_id']} ended: {last['outcome']})" if last.get("goal_id") else ""
            raise RequestError(f"goal {wanted} is not running (the running goal is {running})" if running is not None
                               else f"no goal is running{ended}")
        self.navigator.cancel(now_s, f"cancelled by client {request.client.hex()}")
        self.safety.end_goal()
        self._command_now(now_s)
        return {"goal_id": running, "cancelled": True}

    async def _stop(self, request: Request) -> dict:
        now_s = time.monotonic()
        self.safety.stop(now_s, f"stop requested by client {request.client.hex()}")
        self._command_now(now_s)
        return {"stopped": True}

    async def _estop(self, request: Request) -> dict:
        now_s = time.monotonic()
        engage = request.args["engage"]
        self.safety.estop(engage, now_s)
        self.link.emergency_stop(engage)
        self._command_now(now_s)
        if not engage:
            self.event("estop_released", f"e-stop released by client {request.client.hex()}")
        return {"estop": engage}

    async def _set_pose(self, request: Request) -> dict:
        args = request.args
        fusion = self.config.fusion
        pose = {key: float(args.get(key, getattr(fusion, key))) for key in SET_POSE_KEYS}
        self.event("set_pose", f"pose set by client {request.client.hex()}", **pose)   # recorded before it acts
        self.localiser.apply_event("set_pose", pose)
        self.guard.reset()          # not localised until an image of the new filter is accepted
        return pose

    async def _config(self, request: Request) -> dict:
        return self.config.to_dict()


def _received(t_received_s: float, now_s: float) -> float:
    """A driver's receive time, or now for a source that has none (NaN)."""
    return t_received_s if math.isfinite(t_received_s) else now_s


def _age(now_s: float, then_s: float) -> float | None:
    return None if not math.isfinite(then_s) else round(now_s - then_s, 3)
