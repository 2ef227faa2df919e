"""A closed loop for the navigator's tests: the simulator's differential-drive plant, its true pose
plus noise as the "fused pose", the navigator's commands turned into wheel speeds with the nominal
wheel base (as the daemon's Safety does), one loop period of command latency.

The plant's wheels are off their nominal values (radii +2 % / -2 %, wheel base +3 %), so a command
does not do exactly what it asks: the follower must correct from the pose it is given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from robotd.angles import wrap_angle
from robotd.drivers.sim.plant import DiffDrivePlant, PlantParams
from robotd.navigation.navigator import GoalEvent, Navigator, NavParams

NOMINAL_BASE_M = 0.30
PERIOD_S = 0.005                      # the daemon's update rate, ~200 Hz
VISION_PERIOD_S = 1.0 / 15.0
VISION_DELAY_S = 0.08                 # an image is accepted this long after its exposure
BLUR_RADPS = 0.2
PARAMS = NavParams(cruise_mps=0.4, turn_radps=1.0, max_linear_mps=0.5, max_angular_radps=1.5, max_accel_mps2=0.5,
                   angular_accel_radps2=2.0, position_tolerance_m=0.02, yaw_tolerance_rad=math.radians(1.0),
                   progress_rate_hz=2.0, wheel_base_m=NOMINAL_BASE_M)
COV = np.diag([0.05 ** 2, 0.004 ** 2, math.radians(0.2) ** 2])


def plant_params(scale_r: float = 1.02, scale_l: float = 0.98, scale_b: float = 1.03) -> PlantParams:
    """The wheels off nominal: by default right +2 %, left -2 %, base +3 %."""
    return PlantParams(nominal_wheel_radius_m=0.05, left_wheel_radius_m=0.05 * scale_l,
                       right_wheel_radius_m=0.05 * scale_r, wheel_base_m=NOMINAL_BASE_M * scale_b)


@dataclass
class Run:
    """What a closed-loop run recorded, one row per update."""

    t_s: list[float] = field(default_factory=list)
    truth: list[tuple[float, float, float]] = field(default_factory=list)
    fused: list[tuple[float, float, float]] = field(default_factory=list)
    commands: list[tuple[float, float] | None] = field(default_factory=list)
    events: list[GoalEvent] = field(default_factory=list)

    def kinds(self) -> list[str]:
        return [event.kind for event in self.events]

    def final(self) -> GoalEvent:
        return next(e for e in reversed(self.events) if e.kind not in ("goal_accepted", "goal_progress"))


class Loop:
    """The navigator, the plant and the noise, stepped together.

    Parameters
    ----------
    start : tuple of float
        True start pose (x_m, y_m, yaw_rad).
    params : NavParams
        The navigator's parameters.
    seed : int
        Noise seed.
    position_noise_m, yaw_noise_rad : float
        Standard deviations of the fused pose's error about the truth.
    vision : bool
        Images arrive (``last_vision_t_s`` advances); False: it stays at -inf.
    odometry_yaw_error : float
        The fused yaw drifts from the truth by this fraction of every true yaw change (a wheel-base
        error), until an image is accepted; images exposed while the robot turns faster than
        ``BLUR_RADPS`` give no fix (motion blur), so a turn ends on odometry and the image after it
        corrects the fused yaw.
    """

    def __init__(self, start=(0.0, 0.0, 0.0), params: NavParams = PARAMS, seed: int = 0,
                 position_noise_m: float = 0.002, yaw_noise_rad: float = math.radians(0.1), vision: bool = True,
                 odometry_yaw_error: float = 0.0, plant: PlantParams | None = None) -> None:
        self.plant = DiffDrivePlant(plant if plant is not None else plant_params(), *start)
        self.navigator = Navigator(params)
        self.rng = np.random.default_rng(seed)
        self.position_noise_m = position_noise_m
        self.yaw_noise_rad = yaw_noise_rad
        self.vision = vision
        self.odometry_yaw_error = odometry_yaw_error
        self.yaw_bias_rad = 0.0
        self._accepted_t_s = -math.inf
        self.t_s = 0.0
        self.run = Run()
        self._wheels = (0.0, 0.0)
        self._exposure_rates: dict[float, float] = {}

    def fused(self) -> tuple[float, float, float]:
        x, y, yaw = self.plant.pose
        nx, ny = self.rng.normal(0.0, self.position_noise_m, 2)
        return x + nx, y + ny, yaw + self.yaw_bias_rad + self.rng.normal(0.0, self.yaw_noise_rad)

    def _vision(self, yaw_rate_radps: float) -> None:
        """The newest image processed by now: accepted unless blurred by a fast turn."""
        if not self.vision or self.t_s < VISION_DELAY_S:
            return
        exposed_s = math.floor((self.t_s - VISION_DELAY_S) / VISION_PERIOD_S) * VISION_PERIOD_S
        if exposed_s > self._accepted_t_s and abs(self._exposure_rates.get(exposed_s, 0.0)) < BLUR_RADPS:
            self._accepted_t_s = exposed_s
            self.yaw_bias_rad = 0.0
        self._exposure_rates.setdefault(math.floor(self.t_s / VISION_PERIOD_S) * VISION_PERIOD_S, yaw_rate_radps)

    def observe(self, yaw_step_rad: float) -> tuple[tuple[float, float, float], np.ndarray, float]:
        """(fused pose, its covariance, last accepted exposure time) after the plant's step."""
        self.yaw_bias_rad += self.odometry_yaw_error * yaw_step_rad
        self._vision(yaw_step_rad / PERIOD_S)
        return self.fused(), COV, self._accepted_t_s

    def step(self) -> tuple[float, float] | None:
        """One period: the plant moves on the last wheel command, then the navigator updates."""
        yaw_before = self.plant.pose[2]
        self.plant.step(PERIOD_S, *self._wheels)
        self.t_s += PERIOD_S
        pose, cov, last_vision_t_s = self.observe(float(wrap_angle(self.plant.pose[2] - yaw_before)))
        self.run.fused.append(pose)
        command = self.navigator.update(self.t_s, pose, cov, last_vision_t_s)
        linear, angular = command if command is not None else (0.0, 0.0)
        half = NOMINAL_BASE_M / 2.0
        self._wheels = (linear - angular * half, linear + angular * half)
        self.run.t_s.append(self.t_s)
        self.run.truth.append(self.plant.pose)
        self.run.commands.append(command)
        self.run.events += self.navigator.take_events()
        return command

    def start(self, goal_id: str, tasks) -> None:
        self.navigator.start(goal_id, tuple(tasks), self.t_s)
        self.run.events += self.navigator.take_events()

    def until_done(self, max_s: float = 300.0) -> Run:
        """Step until no goal runs (or ``max_s`` of simulated time: a test failure, not a hang)."""
        end_s = self.t_s + max_s
        while self.navigator.active and self.t_s < end_s:
            self.step()
        assert not self.navigator.active, f"goal still running after {max_s} s: {self.navigator.status()}"
        return self.run

    def for_seconds(self, duration_s: float) -> None:
        end_s = self.t_s + duration_s
        while self.t_s < end_s:
            self.step()


class EstimatorLoop(Loop):
    """The same loop with the real estimator making the fused pose: encoders from the plant at
    200 Hz, vision synthesised from the true pose at 15 Hz (``drivers/sim/fusion_trial``: 0.3 deg /
    1.5 cm noise, 5 % outliers, blind beyond 30 deg of yaw from the axis), 80 ms late; the filter
    with the shipped defaults. x is then odometry's, corrected by the estimated wheel parameters."""

    def __init__(self, start=(0.0, 0.0, 0.0), params: NavParams = PARAMS, seed: int = 0,
                 plant: PlantParams | None = None) -> None:
        from robotd.fusion.estimator import Estimator, FusionConfig

        super().__init__(start, params, seed, plant=plant)
        self.estimator = Estimator(FusionConfig(wheel_radius_m=0.05, wheel_base_m=NOMINAL_BASE_M,
                                                x_m=start[0], y_m=start[1], yaw_rad=start[2]))
        self.estimator.add_encoder(0.0, *self.plant.ticks)
        self._pending: list[tuple[float, float, float, float]] = []   # (arrival_s, exposure_s, yaw, lateral)
        self._frame = 0

    def observe(self, yaw_step_rad: float) -> tuple[tuple[float, float, float], np.ndarray, float]:
        from robotd.drivers.sim.fusion_trial import reported_covariance, vision_measurement

        frame = int(self.t_s / VISION_PERIOD_S + 1e-9)
        if frame > self._frame:
            self._frame = frame
            measured = vision_measurement(self.plant.pose, self.rng)
            if measured is not None:
                self._pending.append((self.t_s + VISION_DELAY_S, self.t_s, *measured))
        self.estimator.add_encoder(self.t_s, *self.plant.ticks)
        while self._pending and self._pending[0][0] <= self.t_s:
            _, exposed_s, yaw, lateral = self._pending.pop(0)
            if self.estimator.add_vision(exposed_s, yaw, lateral, reported_covariance("independent")).accepted:
                self._accepted_t_s = exposed_s
        estimate = self.estimator.estimate
        return (float(estimate.state[0]), float(estimate.state[1]), float(estimate.state[2])), estimate.cov[:3, :3], \
            self._accepted_t_s


def demo_figures(loop: Loop) -> dict:
    """The demo mission (follow y=0 to 8, turn_around, follow y=0.4 to 1, turn_around) in ``loop``:
    each task's final error against the truth, lateral RMS on the lanes once joined, the worst
    overshoot of a stop point, the largest command accelerations."""
    from robotd.navigation.tasks import Follow, TurnAround

    mission = (Follow(0.0, 8.0), TurnAround(), Follow(0.4, 1.0), TurnAround())
    loop.start("demo", mission)
    run = loop.until_done()
    truth, fused, t = np.array(run.truth), np.array(run.fused), np.array(run.t_s)
    ends = run.final().fields["task_ends"]
    end_rows = [int(np.searchsorted(t, end["t_s"])) for end in ends]
    errors = []
    for task, row in zip(mission, end_rows, strict=True):
        x, y, yaw = truth[row]
        if isinstance(task, Follow):
            errors.append((abs(x - task.to_x_m), abs(y - task.lateral_m)))
        else:
            errors.append((abs(float(wrap_angle(yaw - (math.pi if row == end_rows[1] else 0.0)))),))
    out_lane = (t <= end_rows[0] * PERIOD_S) & (truth[:, 0] > 0.5)
    back_lane = (t > t[end_rows[1]]) & (t <= t[end_rows[2]]) & (truth[:, 0] < 6.0)
    commands = np.array([(0.0, 0.0) if c is None else c for c in run.commands])
    rates = np.abs(np.diff(commands, axis=0)).max(axis=0) / PERIOD_S
    return {"out_along_m": errors[0][0], "out_lateral_m": errors[0][1], "turn1_deg": math.degrees(errors[1][0]),
            "back_along_m": errors[2][0], "back_lateral_m": errors[2][1], "turn2_deg": math.degrees(errors[3][0]),
            "rms_out_m": float(np.sqrt(np.mean(truth[out_lane, 1] ** 2))),
            "rms_back_m": float(np.sqrt(np.mean((truth[back_lane, 1] - 0.4) ** 2))),
            # the navigator's own overshoot: of its stop points, on the pose it drives on
            "overshoot_m": max(0.0, fused[: end_rows[0], 0].max() - 8.0, 1.0 - fused[end_rows[1]: end_rows[2], 0].min()),
            "max_accel_mps2": rates[0], "max_angular_accel_radps2": rates[1], "time_s": t[-1]}


def lane_change_overshoot_m(seed: int, learning_band_m: float) -> float:
    """How far a fresh robot (curvature bias not learnt yet) overshoots a lane 0.4 m to its side,
    with the follower's bias learning within ``learning_band_m`` of the line."""
    import dataclasses

    from robotd.navigation.follower import FollowerGains
    from robotd.navigation.tasks import Follow

    params = dataclasses.replace(PARAMS, gains=FollowerGains(learning_band_m=learning_band_m))
    loop = Loop(start=(5.0, 0.0, math.pi), params=params, seed=seed)
    loop.start("lane", [Follow(-0.4, 0.0)])
    run = loop.until_done()
    return max(0.0, -0.4 - float(np.array(run.truth)[:, 1].min()))


if __name__ == "__main__":
    # figures of docs/navigation.md: cd tests && ../.venv/bin/python -m navigation.closed_loop
    def table(title: str, rows: list[dict]) -> None:
        print(title)
        for key in rows[0]:
            values = [row[key] for row in rows]
            print(f"  {key:24s} " + " ".join(f"{value:8.4f}" for value in values) + f"   max {max(values):.4f}")

    table("true pose + noise as the fused pose, fused yaw drifting 3 % of each turn until an image; seeds 0-4",
          [demo_figures(Loop(seed=seed, odometry_yaw_error=0.03)) for seed in range(5)])
    wheels = ((1.02, 0.98, 1.03), (0.98, 1.02, 0.97), (1.02, 1.02, 0.97), (0.98, 0.98, 1.03), (1.02, 1.02, 1.03))
    table("the estimator's fused pose; wheels (k_r, k_l, k_b) = " + ", ".join(map(str, wheels)),
          [demo_figures(EstimatorLoop(seed=seed, plant=plant_params(*scales))) for seed, scales in enumerate(wheels)])
    for band_m in (0.05, 0.15):
        values = [lane_change_overshoot_m(seed, band_m) for seed in range(5)]
        print(f"lane change overshoot, learning band {band_m:.2f} m: " + " ".join(f"{v:.4f}" for v in values)
              + f"   max {max(values):.4f} m")
