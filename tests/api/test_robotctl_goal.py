"""robotctl goal / mission / cancel as a user runs them (a subprocess), and robotd.client.wait_for_goal,
against a real ApiServer (ROUTER + PUB) whose goal handler is the test's: it records the wire form and
publishes scripted goal events on the real PUB socket, as the daemon would."""

import asyncio
import math
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from api.teleop_pty import Pty
from polling import WAIT_S, wait_until

from robotd import client as api
from robotd.wire import RequestError

REPO = Path(__file__).resolve().parents[2]
PROGRESS = {"task_index": 0, "tasks": 1, "task": {"task": "follow", "lateral_m": 0.3, "to_x_m": 8.0},
            "distance_to_go_m": 3.25, "lateral_error_m": 0.012, "elapsed_s": 1.5}
POSE = {"x_m": 8.001, "y_m": 0.298, "yaw_rad": 0.01, "cov": [[1e-4, 0, 0], [0, 4e-4, 0], [0, 0, 1e-4]]}
FINALS = {"goal_reached": POSE, "goal_failed": {**POSE, "cause": "localisation_uncertain"},
          "goal_cancelled": POSE, "goal_preempted": {**POSE, "by": "teleop client 00ab"}}


class ScriptedDaemon:
    """An ApiServer answering ``goal`` with a new goal id and then publishing that goal's events:
    accepted, progress, an event of another goal, and ``final`` (None: the goal never ends);
    ``cancel`` publishes goal_cancelled. A thread publishes a status message every 0.1 s (liveness)."""

    def __init__(self, api_server, final="goal_reached", refuse=None):
        self.requests = []
        self.final = final
        self.refuse = refuse
        self.thread = api_server({"goal": self.goal, "cancel": self.cancel})
        self.stop = threading.Event()
        self.status = threading.Thread(target=self._publish_status, daemon=True)
        self.status.start()

    def _publish_status(self):
        while not self.stop.wait(0.1):
            self.thread.call(lambda: self.thread.server.publish("status", {"t_s": 1.0, "summary": "idle"}))

    def _events(self, events):
        for kind, fields in events:
            self.thread.server.publish("event", {"t_s": 2.0, "kind": kind, "detail": f"{kind} detail", **fields})

    async def goal(self, request):
        self.requests.append(request)
        if self.refuse is not None:
            raise RequestError(self.refuse)
        goal_id = f"g{len(self.requests)}"
        events = [("goal_accepted", {"goal_id": goal_id, "tasks": 1}),
                  ("goal_progress", {"goal_id": goal_id, **PROGRESS}),
                  ("goal_reached", {"goal_id": "another", **POSE})]
        if self.final is not None:
            events.append((self.final, {"goal_id": goal_id, **FINALS[self.final]}))
        asyncio.get_running_loop().call_soon(self._events, events)  # after the reply, as the daemon does
        return {"goal_id": goal_id, "tasks": 1}

    async def cancel(self, request):
        self.requests.append(request)
        asyncio.get_running_loop().call_soon(
            self._events, [("goal_cancelled", {"goal_id": request.args.get("goal_id"), **POSE})])
        return {"cancelled": request.args.get("goal_id")}

    @property
    def endpoints(self):
        return ["--endpoint", self.thread.cmd, "--pub-endpoint", self.thread.pub]

    def close(self):
        self.stop.set()
        self.status.join()


@pytest.fixture
def scripted(api_server):
    made = []

    def make(**kwargs):
        made.append(ScriptedDaemon(api_server, **kwargs))
        return made[-1]

    yield make
    for daemon in made:
        daemon.close()


def robotctl(*args):
    return subprocess.run([sys.executable, "-m", "robotd.tools.robotctl", *args], capture_output=True, text=True,
                          timeout=WAIT_S * 4)


def one_line_error(done, status=2):
    assert done.returncode == status, (done.returncode, done.stdout, done.stderr)
    assert "Traceback" not in done.stderr and done.stderr.count("\n") == 1, done.stderr
    return done.stderr


MISSION_ERRORS = [
    ("mission:\n  - {task: follow, lateral_m: 0, to_x: 8}\n", "step 1 (follow): unknown key 'to_x'",
     "did you mean 'to_x_m'?"),
    ("mission:\n  - turn_around\n  - {task: folow, lateral_m: 0, to_x_m: 8}\n", "step 2: unknown task 'folow'",
     "did you mean 'follow'?"),
    ("mision:\n  - turn_around\n", "a mission file is a map with the key 'mission'", "did you mean 'mission'?"),
    ("mission:\n  - {task: turn_to, yaw_rad: 1.5}\n", "step 1 (turn_to): 'yaw_rad'", "write yaw_deg"),
    ("mission:\n  - {task: go_to, x_m: 1}\n", "step 1 (go_to): 'y_m' is missing", "go_to needs x_m, y_m"),
    ("mission:\n  - {task: follow, lateral_m: .nan, to_x_m: 3}\n", "step 1 (follow): 'lateral_m'", "finite"),
    ("mission:\n  - turn_around\n  - {task: wait, duration_s: 4000}\n", "step 2 (wait): 'duration_s' = 4000",
     "[0, 3600]"),
    ("mission:\n  - {task: follow, lateral_m: 0, to_x_m: 2, speed_mps: -0.1}\n", "step 1 (follow): 'speed_mps'",
     "must be > 0"),
    ("mission:\n  - {task: turn_to, yaw_deg: 400}\n", "step 1 (turn_to): 'yaw_deg' = 400", "+-360 deg"),
    ("mission:\n  - {task: [follow], lateral_m: 0}\n", "step 1: unknown task ['follow']", "tasks: follow, go_to"),
    ("mission:\n  - 3\n", "step 1 must be a map with 'task'", "got int"),
    ("mission: []\n", "'mission' must be a non-empty list", ""),
    ("mission:\n  - turn_around\nspeed: 3\n", "unknown key 'speed'", ""),
    ("mission: [\n", "not valid YAML", "line"),
]


@pytest.mark.parametrize("text, where, hint", MISSION_ERRORS)
def test_mission_file_errors_name_the_file_step_and_key(tmp_path, text, where, hint):
    (tmp_path / "m.yaml").write_text(text)
    # no daemon at that endpoint: a bad file is refused before anything is sent
    message = one_line_error(robotctl("--endpoint", "tcp://127.0.0.1:9", "mission", str(tmp_path / "m.yaml")))
    assert message.startswith(f"robotctl: {tmp_path / 'm.yaml'}: {where}") and hint in message, message


@pytest.mark.parametrize("args, words", [
    (["goal", "follow", "--lateral-m", "0.3"], "required: --to-x-m"),
    (["goal", "follow", "--lateral-m", "nan", "--to-x-m", "8"], "--lateral-m: must be a finite number"),
    (["goal", "turn-to", "--yaw-deg", "400"], "--yaw-deg = 400 is beyond +-360 deg"),
    (["goal", "wait", "--duration-s", "-1"], "--duration-s = -1 must be within [0, 3600] s"),
    (["goal", "fly"], "invalid choice: 'fly'"),
    (["mission", "no-such-file.yaml"], "no-such-file.yaml: cannot read mission file"),
])
def test_goal_argument_errors_are_one_line_status_2(args, words):
    message = one_line_error(robotctl("--endpoint", "tcp://127.0.0.1:9", *args))
    assert words in message, message


def test_wire_form_sent_degrees_as_radians(scripted, tmp_path):
    daemon = scripted()
    (tmp_path / "m.yaml").write_text("mission:\n  - {task: go_to, x_m: 2, y_m: -0.25, yaw_deg: -90}\n"
                                     "  - turn_around\n  - {task: wait, duration_s: 1.5}\n")
    commands = [["goal", "follow", "--lateral-m", "0.3", "--to-x-m", "8"],
                ["goal", "follow", "--lateral-m", "-0.2", "--to-x-m", "1", "--speed-mps", "0.25"],
                ["goal", "go-to", "--x-m", "3", "--y-m", "0.1"], ["goal", "go-to", "--x-m", "3", "--y-m", "0.1",
                                                                  "--yaw-deg", "180"],
                ["goal", "turn-to", "--yaw-deg", "90"], ["goal", "turn-around"], ["goal", "wait", "--duration-s", "2"],
                ["mission", str(tmp_path / "m.yaml")], ["mission", str(REPO / "docs/missions/corridor-and-back.yaml")]]
    for number, args in enumerate(commands, 1):
        done = robotctl(*daemon.endpoints, *args, "--no-wait")
        assert (done.returncode, done.stdout) == (0, f"g{number}\n"), done.stderr
    assert [request.args for request in daemon.requests] == [
        {"task": "follow", "lateral_m": 0.3, "to_x_m": 8.0},
        {"task": "follow", "lateral_m": -0.2, "to_x_m": 1.0, "speed_mps": 0.25},
        {"task": "go_to", "x_m": 3.0, "y_m": 0.1}, {"task": "go_to", "x_m": 3.0, "y_m": 0.1, "yaw_rad": math.pi},
        {"task": "turn_to", "yaw_rad": math.pi / 2}, {"task": "turn_around"}, {"task": "wait", "duration_s": 2.0},
        {"mission": [{"task": "go_to", "x_m": 2.0, "y_m": -0.25, "yaw_rad": -math.pi / 2}, {"task": "turn_around"},
                     {"task": "wait", "duration_s": 1.5}]},
        {"mission": [{"task": "follow", "lateral_m": 0.0, "to_x_m": 8.0}, {"task": "turn_around"},
                     {"task": "follow", "lateral_m": 0.4, "to_x_m": 1.0}, {"task": "turn_around"}]}]


def test_reached_is_status_0_with_progress_lines_and_the_final_pose(scripted):
    daemon = scripted()
    done = robotctl(*daemon.endpoints, "goal", "follow", "--lateral-m", "0.3", "--to-x-m", "8")
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == [
        "goal g1 accepted: 1 task",
        "goal g1 task 1/1 follow: 3.25 m to go, lateral error +0.012 m, 1.5 s",
        "goal g1 reached; final pose x 8.001 m, y +0.298 m, yaw +0.6 deg (sd 0.010 m, 0.020 m, 0.57 deg)"]
    assert done.stderr == ""


@pytest.mark.parametrize("final, words", [("goal_failed", "goal g1 failed (localisation_uncertain): goal_failed detail"),
                                          ("goal_cancelled", "goal g1 cancelled: goal_cancelled detail"),
                                          ("goal_preempted", "goal g1 preempted by teleop client 00ab")])
def test_failed_cancelled_preempted_are_status_1_with_the_cause(scripted, final, words):
    daemon = scripted(final=final)
    message = one_line_error(robotctl(*daemon.endpoints, "goal", "turn-around"), status=1)
    assert message.startswith(f"robotctl: {words}") and "final pose x 8.001 m" in message, message


def test_rejected_by_the_daemon_is_status_2(scripted):
    daemon = scripted(refuse="not localised: no image accepted since start")
    message = one_line_error(robotctl(*daemon.endpoints, "goal", "follow", "--lateral-m", "0.9", "--to-x-m", "8"))
    assert message == "robotctl: goal rejected: not localised: no image accepted since start\n"


def test_ctrl_c_while_waiting_cancels_the_goal(scripted):
    daemon = scripted(final=None)
    # A shell without job control starts background commands with SIGINT ignored, and Python then
    # installs no KeyboardInterrupt handler: the child gets the default disposition a terminal gives.
    process = subprocess.Popen([sys.executable, "-m", "robotd.tools.robotctl", *daemon.endpoints, "goal", "wait",
                                "--duration-s", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(process.stdout), daemon=True)
    reader.start()
    try:
        assert wait_until(lambda: any("task 1/1" in line for line in lines)), lines
        process.send_signal(signal.SIGINT)
        assert process.wait(WAIT_S) == 130
    finally:
        process.kill()
        process.wait()
    assert [(request.cmd, request.args) for request in daemon.requests[1:]] == [("cancel", {"goal_id": "g1"})]
    assert process.stderr.read() == "robotctl: interrupted: goal g1 cancelled\n"


def test_cancel_command(scripted):
    daemon = scripted()
    for args, sent in ((["cancel"], {}), (["cancel", "g7"], {"goal_id": "g7"})):
        done = robotctl(*daemon.endpoints, *args)
        assert done.returncode == 0, done.stderr
        assert daemon.requests[-1].cmd == "cancel" and daemon.requests[-1].args == sent


def test_no_published_messages_is_status_4(api_server):
    server = api_server({})  # answers nothing, publishes nothing
    message = one_line_error(robotctl("--endpoint", server.cmd, "--pub-endpoint", server.pub, "--timeout-s", "0.5",
                                      "goal", "turn-around"), status=4)
    assert f"nothing published on {server.pub} within 0.5 s" in message


# ---------------------------------------------------------------------------- the library
def test_wait_for_goal_reports_only_that_goals_events_and_returns_the_final_one(scripted):
    daemon = scripted(final="goal_failed")
    where = api.settings(endpoint=daemon.thread.cmd, pub_endpoint=daemon.thread.pub)
    sub = api.goal_subscriber(where)
    client = api.Client(where)
    try:
        goal_id = client.request("goal", {"task": "turn_around"})["goal_id"]
        seen = []
        final = api.wait_for_goal(sub, goal_id, WAIT_S, seen.append)
    finally:
        sub.close()
        client.close()
    assert [event["kind"] for event in seen] == ["goal_accepted", "goal_progress", "goal_failed"]
    assert {event["goal_id"] for event in seen} == {goal_id} and final is seen[-1]
    assert final["cause"] == "localisation_uncertain" and final["x_m"] == POSE["x_m"]


def test_wait_for_goal_timeout_and_silence_are_clear_errors(scripted):
    daemon = scripted(final=None)
    where = api.settings(endpoint=daemon.thread.cmd, pub_endpoint=daemon.thread.pub)
    sub = api.goal_subscriber(where)
    try:
        with pytest.raises(api.GoalTimeout, match="goal g9 did not end within 0.5 s"):
            api.wait_for_goal(sub, "g9", 0.5)   # status keeps coming: the daemon is alive
        daemon.close()                           # the daemon goes silent
        with pytest.raises(api.NoReply, match="published nothing for 1 s while goal g9 ran"):
            api.wait_for_goal(sub, "g9", None, silent_s=1.0)
    finally:
        sub.close()


def test_wait_for_goal_falls_back_on_the_status_when_the_event_was_missed(api_server):
    server = api_server({})
    stop = threading.Event()
    status = {"t_s": 3.0, "goal": {"state": "idle", "goal_id": None,
                                   "last": {"goal_id": "g3", "outcome": "failed", "cause": "estop"}}}

    def publish():
        while not stop.wait(0.1):
            server.call(lambda: server.server.publish("status", status))

    publisher = threading.Thread(target=publish)
    publisher.start()
    try:
        sub = api.goal_subscriber(api.settings(endpoint=server.cmd, pub_endpoint=server.pub))
        final = api.wait_for_goal(sub, "g3", WAIT_S)
        sub.close()
    finally:
        stop.set()
        publisher.join()
    assert (final["kind"], final["cause"]) == ("goal_failed", "estop")


def test_progress_is_a_live_line_on_a_terminal(scripted):
    daemon = scripted()
    session = Pty(*daemon.endpoints, "goal", "follow", "--lateral-m", "0.3", "--to-x-m", "8")
    try:
        assert wait_until(session.exited) and session.status == 0
        assert wait_until(lambda: b"reached" in session.output)
    finally:
        session.kill()
    output = bytes(session.output).decode()
    assert "\rgoal g1 accepted: 1 task\x1b[K\rgoal g1 task 1/1 follow: 3.25 m to go" in output
    assert "\x1b[K\r\ngoal g1 reached; final pose" in output  # the live line closed before the result


def test_progress_of_a_turn_shows_the_angle_to_turn_not_a_distance():
    from robotd.tools.robotctl_goal import event_text

    event = {"kind": "goal_progress", "goal_id": "g2", "task_index": 1, "tasks": 4, "task": {"task": "turn_around"},
             "distance_to_go_m": 0.0, "lateral_error_m": -1e-6, "elapsed_s": 24.0, "yaw_to_go_rad": -math.pi / 4}
    assert event_text(event) == "goal g2 task 2/4 turn_around: -45.0 deg to turn, 24.0 s"
    follow = {**{key: value for key, value in event.items() if key != "yaw_to_go_rad"}, "task": {"task": "follow"}}
    assert event_text(follow) == "goal g2 task 2/4 follow: 0.00 m to go, lateral error +0.000 m, 24.0 s"
