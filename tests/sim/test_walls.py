"""The corridor's walls in the plant: the footprint stops where it touches, the wheels stall (the
encoders count only what the robot did), one contact per touch, and the robot can drive away."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from robotd.drivers.samples import tick_delta
from robotd.drivers.sim.plant import CONTACT_RELEASE_M, DiffDrivePlant, PlantParams, Walls

DT_S = 0.005
WALLS = Walls(half_width_m=1.0, x_min_m=-1.0, x_max_m=10.0, footprint_radius_m=0.18)
# (wall, start pose, heading towards it, where the centre must stop)
APPROACHES = [
    ("left", (2.0, 0.3, math.pi / 2), ("y", 0.82)),
    ("right", (2.0, -0.3, -math.pi / 2), ("y", -0.82)),
    ("end", (9.0, 0.2, 0.0), ("x", 9.82)),
    ("start", (0.0, -0.1, math.pi), ("x", -0.82)),
]


def make_plant(pose, **params) -> DiffDrivePlant:
    defaults = {"max_wheel_accel_mps2": 2.0, "wheel_base_m": 0.3}
    return DiffDrivePlant(PlantParams(**{**defaults, **params}), *pose, walls=WALLS)


def drive(plant: DiffDrivePlant, seconds: float, left_mps: float, right_mps: float) -> None:
    for _ in range(round(seconds / DT_S)):
        plant.step(DT_S, left_mps, right_mps)


@pytest.mark.parametrize("wall, pose, stop", APPROACHES, ids=[a[0] for a in APPROACHES])
def test_driving_into_a_wall_stops_at_the_footprints_contact_once_and_the_robot_can_back_away(wall, pose, stop):
    plant = make_plant(pose)
    axis, at_m = stop
    drive(plant, 4.0, 0.4, 0.4)                  # 0.5-0.8 m to go at 0.4 m/s: well into the wall
    x_m, y_m, yaw_rad = plant.pose
    assert (x_m if axis == "x" else y_m) == pytest.approx(at_m, abs=1e-12)   # where the disc touches
    assert yaw_rad == pytest.approx(pose[2])
    assert plant.wheel_speeds_mps == (0.0, 0.0)   # stalled, not spinning against the wall
    contacts = plant.take_contacts()
    assert [c.wall for c in contacts] == [wall] and plant.collisions == 1
    assert (contacts[0].x_m, contacts[0].y_m) == (x_m, y_m)
    # pushing on: the wheels do not turn, no second contact
    ticks = plant.ticks
    drive(plant, 1.0, 0.4, 0.4)
    assert plant.ticks == ticks and plant.pose == (x_m, y_m, yaw_rad)
    assert plant.take_contacts() == [] and plant.collisions == 1
    # backing away works at once, and driving in again is a new contact
    drive(plant, 1.0, -0.3, -0.3)
    gap_m = abs((plant.pose[0] if axis == "x" else plant.pose[1]) - at_m)
    assert gap_m > 0.2
    drive(plant, 3.0, 0.4, 0.4)
    assert [c.wall for c in plant.take_contacts()] == [wall] and plant.collisions == 2


def test_a_robot_against_a_wall_turns_on_the_spot_and_drives_off_once_it_faces_away():
    plant = make_plant((2.0, 0.5, math.pi / 2))
    drive(plant, 2.0, 0.3, 0.3)
    assert plant.pose[1] == pytest.approx(0.82, abs=1e-12) and plant.collisions == 1
    plant.take_contacts()
    ticks = plant.ticks
    drive(plant, 2.0, 0.1, -0.1)                  # turn right on the spot: the disc stays clear
    drive(plant, 0.5, 0.0, 0.0)
    x_m, y_m, yaw_rad = plant.pose
    assert (x_m, y_m) == pytest.approx((2.0, 0.82), abs=1e-12)
    assert 0.1 < yaw_rad < 0.4                     # still heading a little into the wall
    left, right = (tick_delta(new, old) for new, old in zip(plant.ticks, ticks))
    assert left > 500 and right < -500             # the wheels really turned
    ticks = plant.ticks
    drive(plant, 1.0, 0.3, 0.3)                    # forward: the wall still blocks it, wheels stall
    assert plant.pose == (x_m, y_m, yaw_rad) and plant.ticks == ticks
    drive(plant, 0.8, 0.1, -0.1)
    drive(plant, 0.5, 0.0, 0.0)
    assert plant.pose[2] < 0.0                     # now heading away from the wall
    drive(plant, 2.0, 0.3, 0.3)
    assert plant.pose[0] > 2.3 and plant.pose[1] < 0.82 - 0.05
    assert plant.take_contacts() == [] and plant.collisions == 1


def test_an_oblique_hit_stops_the_robot_it_does_not_slide_along_the_wall():
    plant = make_plant((2.0, 0.5, math.radians(30.0)))
    drive(plant, 3.0, 0.4, 0.4)
    x_m, y_m, _ = plant.pose
    assert y_m == pytest.approx(0.82, abs=1e-12)
    assert x_m == pytest.approx(2.0 + 0.32 / math.tan(math.radians(30.0)), abs=1e-9)
    assert plant.wheel_speeds_mps == (0.0, 0.0) and plant.collisions == 1


def test_in_a_corner_both_walls_stop_the_robot_and_each_is_one_contact():
    plant = make_plant((9.5, 0.5, math.radians(45.0)))
    drive(plant, 3.0, 0.4, 0.4)
    x_m, y_m, _ = plant.pose
    assert x_m <= WALLS.x_max_m - 0.18 and y_m <= WALLS.half_width_m - 0.18
    assert max(x_m - (WALLS.x_max_m - 0.18), y_m - (WALLS.half_width_m - 0.18)) == 0.0
    walls = [c.wall for c in plant.take_contacts()]
    assert walls in (["end"], ["left"], ["left", "end"], ["end", "left"])
    # turned towards the other wall it meets that one too, once
    drive(plant, 0.5, -0.2, 0.2)
    drive(plant, 3.0, 0.4, 0.4)
    walls += [c.wall for c in plant.take_contacts()]
    assert sorted(walls) == ["end", "left"] and plant.collisions == 2


def test_encoders_tell_the_truth_about_a_run_with_wall_hits():
    """Dead reckoning from the ticks with the true radii and wheel base follows the true pose
    through wall contacts: a stalled wheel does not tick, a turning one does."""
    params = {"left_wheel_radius_m": 0.051, "right_wheel_radius_m": 0.049, "wheel_base_m": 0.309}
    plant = make_plant((1.0, 0.0, math.radians(60.0)), **params)
    x_m, y_m, yaw_rad = plant.pose
    ticks = plant.ticks
    commands = [(3.0, 0.4, 0.4), (1.5, 0.2, -0.2), (2.0, 0.4, 0.3), (1.0, -0.3, -0.3), (2.5, 0.1, 0.5),
                (4.0, 0.5, 0.5), (2.0, -0.2, 0.2), (5.0, 0.4, 0.45)]
    for seconds, left_mps, right_mps in commands:
        for _ in range(round(seconds / DT_S)):
            plant.step(DT_S, left_mps, right_mps)
            new = plant.ticks
            left_m, right_m = (tick_delta(now, old) / 2048 * 2 * math.pi * r for now, old, r in
                               zip(new, ticks, (0.051, 0.049)))
            ticks = new
            dyaw = (right_m - left_m) / 0.309
            heading = yaw_rad + dyaw / 2
            x_m += 0.5 * (left_m + right_m) * math.cos(heading)
            y_m += 0.5 * (left_m + right_m) * math.sin(heading)
            yaw_rad += dyaw
    assert plant.collisions == 2      # the left wall twice
    true_x, true_y, true_yaw = plant.pose
    assert (x_m, y_m) == pytest.approx((true_x, true_y), abs=0.005)   # a few ticks' quantisation
    assert math.remainder(yaw_rad - true_yaw, 2 * math.pi) == pytest.approx(0.0, abs=0.01)


def test_slipping_wheels_pressing_on_a_wall_stay_one_contact_and_never_pass_it():
    plant = DiffDrivePlant(PlantParams(slip_std=0.05), 2.0, 0.0, math.radians(80.0), walls=WALLS,
                           rng=np.random.default_rng(4))
    for _ in range(2000):
        plant.step(DT_S, 0.4, 0.4)
        assert abs(plant.pose[1]) <= WALLS.centre_limits()[3]
    assert plant.collisions == 1


@pytest.mark.parametrize("walls, message", [
    ({"half_width_m": 0.15}, "too narrow for a robot footprint of radius 0.18"),
    ({"x_max_m": -0.7}, "leave no room"),
    ({"footprint_radius_m": 0.0}, "footprint_radius_m must be finite and > 0"),
    ({"x_min_m": math.nan}, "leave no room"),
])
def test_impossible_walls_say_why(walls, message):
    with pytest.raises(ValueError, match=message):
        Walls(**{"half_width_m": 1.0, "x_min_m": -1.0, "x_max_m": 10.0, "footprint_radius_m": 0.18, **walls})


@pytest.mark.parametrize("pose, message", [
    ((0.0, 0.9, 0.0), "cross the left wall at y = 1 m: y_m must be <= 0.82, got 0.9"),
    ((0.0, -0.83, 0.0), "right wall at y = -1 m: y_m must be >= -0.82, got -0.83"),
    ((-0.9, 0.0, 0.0), "start wall at x = -1 m: x_m must be >= -0.82"),
    ((9.9, 0.0, 0.0), "end wall at x = 10 m: x_m must be <= 9.82"),
])
def test_a_start_through_a_wall_is_refused_naming_the_wall(pose, message):
    with pytest.raises(ValueError, match=message):
        make_plant(pose)


def test_without_walls_the_plant_drives_anywhere():
    plant = DiffDrivePlant(PlantParams(), 0.0, 0.9, math.pi / 2)
    drive(plant, 2.0, 0.5, 0.5)
    assert plant.pose[1] > 1.5 and plant.collisions == 0


def test_backing_off_less_than_the_release_distance_is_still_the_same_contact():
    plant = make_plant((2.0, 0.5, math.pi / 2))
    drive(plant, 2.0, 0.3, 0.3)
    drive(plant, 0.1, -0.02, -0.02)
    drive(plant, 0.1, 0.0, 0.0)
    assert 0.0 < WALLS.centre_limits()[3] - plant.pose[1] < CONTACT_RELEASE_M
    drive(plant, 1.0, 0.3, 0.3)
    assert plant.collisions == 1
    drive(plant, 0.5, -0.1, -0.1)                  # ~4 cm off: the contact is over
    drive(plant, 1.0, 0.3, 0.3)
    assert plant.collisions == 2


def test_truth_bodies_carry_the_collision_count_and_old_bodies_still_decode():
    import msgpack

    from robotd.drivers.sim.truth import TruthSample, decode_truth, encode_truth

    sample = TruthSample(1.5, 2.0, 0.82, 1.2, 0.3, 0.3, 0.0, 0.0, collisions=3)
    assert decode_truth(encode_truth(sample)) == sample
    old = {"v": 1, "t_s": 1.5, "x_m": 2.0, "y_m": 0.82, "yaw_rad": 1.2, "left_cmd_mps": 0.3,
           "right_cmd_mps": 0.3, "left_mps": 0.0, "right_mps": 0.0}
    assert decode_truth(msgpack.packb(old)) == TruthSample(1.5, 2.0, 0.82, 1.2, 0.3, 0.3, 0.0, 0.0, collisions=0)
    with pytest.raises(ValueError, match="lacks or mangles field 'x_m'"):
        decode_truth(msgpack.packb({k: v for k, v in old.items() if k != "x_m"}))


# --- the running simulator: real pty, real link, real sockets -------------------------------------------
WAIT_S = 15.0   # generous: two shared cores


def test_the_simulator_stops_the_robot_at_a_wall_and_publishes_one_collision_event():
    import msgpack
    from polling import wait_until

    from robotd.drivers.camera.stream import subscribe
    from robotd.drivers.mcu.link import LinkConfig, LinkState, McuLink
    from robotd.drivers.sim.simulator import Simulator, SimulatorConfig
    from robotd.drivers.sim.truth import EVENT_TOPIC, TRUTH_TOPIC, decode_truth

    config = SimulatorConfig(camera_enabled=False, initial_pose=(1.0, 0.6, math.pi / 2), x_range_m=(-1.0, 8.0),
                             camera_endpoint="tcp://127.0.0.1:*")
    with Simulator(config) as sim:
        socket = subscribe(sim.camera_endpoint, (TRUTH_TOPIC, EVENT_TOPIC), hwm_messages=10_000)
        events: list[dict] = []
        truths = []

        def receive() -> None:
            while socket.poll(0):
                topic, body = socket.recv_multipart()
                if topic == EVENT_TOPIC:
                    events.append(msgpack.unpackb(body))
                else:
                    truths.append(decode_truth(body))

        try:
            assert wait_until(lambda: receive() or truths, WAIT_S)      # subscribed before driving
            with McuLink(sim.mcu_path, LinkConfig(backoff_max_s=0.2)) as link:
                assert wait_until(lambda: link.state is LinkState.UP, WAIT_S), link.reason
                link.set_velocity(0.2, 0.2)
                assert wait_until(lambda: receive() or events, WAIT_S)
                pushed_from_s = time.monotonic()
                # keep pushing against the wall for a while: still the one contact
                assert wait_until(lambda: receive() or (truths[-1].t_s > pushed_from_s + 1.0), WAIT_S)
                pushing = truths[-1]
                link.set_velocity(-0.2, -0.2)
                assert wait_until(lambda: receive() or truths[-1].y_m < 0.6, WAIT_S)
                link.set_velocity(0.0, 0.0)
        finally:
            receive()
            socket.close(linger=0)
    assert [event["kind"] for event in events] == ["collision"]
    event = events[0]
    assert event["wall"] == "left" and event["collisions"] == 1
    assert event["y_m"] == pytest.approx(0.82, abs=1e-12) and event["x_m"] == pytest.approx(1.0, abs=0.01)
    assert event["detail"].startswith("left wall: robot stopped at x=1.0")
    assert pushing.y_m == pytest.approx(0.82, abs=1e-12) and pushing.collisions == 1
    assert (pushing.left_cmd_mps, pushing.right_cmd_mps) == pytest.approx((0.2, 0.2))
    assert (pushing.left_mps, pushing.right_mps) == pytest.approx((0.0, 0.0), abs=1e-9)   # stalled
    assert all(t.y_m <= 0.82 + 1e-12 for t in truths) and truths[-1].collisions == 1

