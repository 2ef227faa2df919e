"""robotctl: talk to a running robotd over its ZeroMQ API (docs/api.md).

    robotctl status [--json]              the daemon's status (human-readable, or the reply as JSON)
    robotctl watch [--for-s S]            live pose, rates, status and events (redrawn in place on a
                                          terminal, one line per second and per event otherwise)
    robotctl teleop                       drive with the arrow keys or WASD (see below)
    robotctl velocity LINEAR ANGULAR      one velocity command, m/s and rad/s (--ttl-s, default 0.5)
    robotctl stop                         stop the robot
    robotctl estop on|off                 engage or release the e-stop
    robotctl set-pose X Y YAW_DEG         reset the pose estimate (m, m, deg; --std-m, --yaw-std-deg)
    robotctl config                       the daemon's effective configuration (JSON)
    robotctl goal follow --lateral-m L --to-x-m X [--speed-mps V]
                                          hold y = L (m, left positive) up to x = X, then stop
    robotctl goal go-to --x-m X --y-m Y [--yaw-deg A]
    robotctl goal turn-to --yaw-deg A     turn in place to a heading (deg, counter-clockwise from +x)
    robotctl goal turn-around             face the other way along the corridor
    robotctl goal wait --duration-s T     stand still
    robotctl mission FILE.yaml            the steps of a mission file (docs/missions/corridor-and-back.yaml)
    robotctl cancel [GOAL_ID]             cancel the running goal
    robotctl keygen DIR [--name NAME]     write a CURVE key pair NAME.key / NAME.key_secret

Where the daemon is: ``--endpoint`` (requests) and ``--pub-endpoint`` (published messages), or the
``api`` section of ``--config ROBOT.yaml``, or the default ipc:// sockets of this machine
(``$RUNTIME_DIRECTORY``, ``$XDG_RUNTIME_DIR/robotd``, ``/run/robotd``). With CURVE, ``--server-key``
is the daemon's public key file and ``--key`` this client's ``NAME.key_secret`` (whose public half
must be in the daemon's ``api.curve_allow_dir``).

teleop: a key held drives (up/w forward, down/s back, left/a and right/d turn), renewing the command's
time-to-live while the terminal repeats the key; no repeat within the hold window (release), space
or k stop; + and - change the speed; q, Ctrl-C, Ctrl-D, a hang-up of the terminal or SIGTERM stop
the robot and quit. The terminal is restored on every exit.

goal and mission wait for the goal's end and show its progress (a live line on a terminal, one line
per event otherwise); ``--no-wait`` prints the goal id once accepted. Ctrl-C while waiting cancels
the goal. Headings are degrees on the command line and in mission files, radians on the wire. Exit
status 0 reached; 1 failed, cancelled or preempted (the cause is printed); 2 rejected (by robotctl
or by the daemon); 130 interrupted (the goal cancelled).

Every request has a timeout (``--timeout-s``, default 3): robotctl never hangs on a daemon that is
not running. Exit status: 0 done; 1 the daemon refused the request (its error is printed);
2 bad arguments, a bad config or key file; 4 no reply from the daemon (not running, wrong
endpoint, or a CURVE key it does not accept); 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import zmq.auth

from robotd.client import DEFAULT_TIMEOUT_S, Client, NoReply, Refused, SetupError, settings
from robotd.tools.cli import EXIT_FAILURE, ArgumentParser, CliError, finite_float, run_main
from robotd.tools.robotctl_goal import add_commands as add_goal_commands
from robotd.tools.robotctl_goal import cmd_cancel, goal_from_args, run_goal

PROG = "robotctl"
EXIT_NO_DAEMON = 4


# ---------------------------------------------------------------------------- simple commands
def render(value: Any, indent: int = 0) -> list[str]:
    """A nested status map as indented ``key: value`` lines (floats to 4 significant digits)."""
    lines = []
    for key, item in value.items() if isinstance(value, dict) else []:
        if key in ("v", "seq", "t_s"):
            continue
        if isinstance(item, dict) and item:
            lines.append(f"{'  ' * indent}{key}:")
            lines.extend(render(item, indent + 1))
        else:
            lines.append(f"{'  ' * indent}{key}: {compact(item)}")
    return lines


def compact(value: Any) -> str:
    """One value on one line: 4 significant digits, ``-`` for nil."""
    if value is None or value == "":
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, dict):
        return ", ".join(f"{key} {compact(item)}" for key, item in value.items()) or "-"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(compact(item) for item in value) + "]"
    return str(value)


def cmd_status(client: Client, args: argparse.Namespace) -> int:
    result = client.request("status")
    if args.json:
        print(json.dumps(result, indent=2, sort_keys=True, default=repr))
    else:
        print("\n".join(render(result)))
    return 0


def cmd_simple(client: Client, args: argparse.Namespace) -> int:
    """stop, estop, velocity, set-pose, config: one request, its result as JSON."""
    if args.command == "stop":
        result = client.request("stop")
    elif args.command == "estop":
        result = client.request("estop", {"engage": args.state == "on"})
    elif args.command == "velocity":
        result = client.request("velocity", {"linear_mps": args.linear_mps, "angular_radps": args.angular_radps,
                                             "ttl_s": args.ttl_s})
    elif args.command == "set-pose":
        pose = {"x_m": args.x_m, "y_m": args.y_m, "yaw_rad": math.radians(args.yaw_deg)}
        if args.std_m is not None:
            pose.update(x_std_m=args.std_m, y_std_m=args.std_m)
        if args.yaw_std_deg is not None:
            pose["yaw_std_rad"] = math.radians(args.yaw_std_deg)
        result = client.request("set_pose", pose)
    else:
        result = client.request("config")
    print(json.dumps(result, indent=2 if args.command == "config" else None, sort_keys=True, default=repr))
    return 0


def cmd_keygen(args: argparse.Namespace) -> int:
    directory = Path(args.directory)
    files = [directory / f"{args.name}.key", directory / f"{args.name}.key_secret"]
    existing = [str(path) for path in files if path.exists()]
    if existing:
        raise CliError(f"{existing[0]} exists: not overwriting a key (remove it first, or choose --name)")
    try:
        directory.mkdir(parents=True, exist_ok=True)
        public, secret = zmq.auth.create_certificates(directory, args.name)
        os.chmod(secret, 0o600)
    except OSError as exc:
        raise CliError(f"{directory}: cannot write the keys: {exc.strerror or exc}") from None
    print(f"{public}: public key. Daemon: copy a client's into api.curve_allow_dir; clients: --server-key")
    print(f"{secret}: secret key (mode 600, keep it private). Daemon: api.curve_secret_key_file; clients: --key")
    return 0


# ---------------------------------------------------------------------------- arguments
def _connection_flags(under_command: bool) -> ArgumentParser:
    """The flags that say where the daemon is; accepted before and after the command name.

    After it (``under_command``) they default to "not given", so they never undo the same flag given
    before the command.
    """
    flags = ArgumentParser(add_help=False)
    unset: Any = argparse.SUPPRESS
    flags.add_argument("--config", default=unset if under_command else None,
                       help="the daemon's ROBOT.yaml: endpoints and CURVE server key from its api section")
    flags.add_argument("--endpoint", default=unset if under_command else None,
                       help="request endpoint (api.cmd_endpoint), e.g. tcp://127.0.0.1:7001")
    flags.add_argument("--pub-endpoint", default=unset if under_command else None,
                       help="published-messages endpoint (api.pub_endpoint)")
    flags.add_argument("--server-key", default=unset if under_command else None,
                       help="the daemon's CURVE public key file (NAME.key)")
    flags.add_argument("--key", default=unset if under_command else None,
                       help="this client's CURVE key file (NAME.key_secret)")
    flags.add_argument("--timeout-s", type=finite_float, default=unset if under_command else DEFAULT_TIMEOUT_S,
                       help=f"how long to wait for each reply, s (default {DEFAULT_TIMEOUT_S:g})")
    return flags


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = ArgumentParser(prog=PROG, description="Talk to a running robotd (docs/api.md).",
                            parents=[_connection_flags(False)],
                            epilog="goal and mission wait for the goal's end; Ctrl-C while waiting cancels the goal. "
                                   "Exit status: 0 done (the goal reached), 1 refused by the daemon (the goal failed, "
                                   "was cancelled or preempted), 2 bad arguments or files (the goal rejected), "
                                   "4 no reply from the daemon, 130 interrupted.")
    flags = _connection_flags(True)
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, help: str, parsers: Any = commands, parents: tuple | list = (), connection: bool = True,
                **kwargs: Any) -> argparse.ArgumentParser:
        return parsers.add_parser(name, help=help, parents=[*([flags] if connection else []), *parents], **kwargs)

    status = command("status", help="the daemon's status")
    status.add_argument("--json", action="store_true", help="the status reply as JSON")
    watch = command("watch", help="live pose, rates, status and events")
    watch.add_argument("--for-s", type=finite_float, default=None, help="stop after this many seconds")
    teleop = command("teleop", help="drive with the arrow keys or WASD")
    teleop.add_argument("--linear-mps", type=finite_float, default=0.2, help="forward speed, m/s (default 0.2)")
    teleop.add_argument("--angular-radps", type=finite_float, default=0.8, help="turn rate, rad/s (default 0.8)")
    teleop.add_argument("--ttl-s", type=finite_float, default=0.5, help="time-to-live of each command, s (default 0.5)")
    teleop.add_argument("--repeat-delay-s", type=finite_float, default=0.7,
                        help="how long a first key press drives before the terminal's key repeat must begin, s "
                             "(default 0.7; above your keyboard's repeat delay)")
    velocity = command("velocity", help="one velocity command")
    velocity.add_argument("linear_mps", type=finite_float, metavar="LINEAR_MPS")
    velocity.add_argument("angular_radps", type=finite_float, metavar="ANGULAR_RADPS")
    velocity.add_argument("--ttl-s", type=finite_float, default=0.5, help="time-to-live, s (default 0.5, at most 1)")
    command("stop", help="stop the robot")
    estop = command("estop", help="engage (on) or release (off) the e-stop")
    estop.add_argument("state", choices=("on", "off"))
    set_pose = command("set-pose", help="reset the pose estimate")
    set_pose.add_argument("x_m", type=finite_float, metavar="X_M")
    set_pose.add_argument("y_m", type=finite_float, metavar="Y_M")
    set_pose.add_argument("yaw_deg", type=finite_float, metavar="YAW_DEG")
    set_pose.add_argument("--std-m", type=finite_float, help="standard deviation of x and y, m")
    set_pose.add_argument("--yaw-std-deg", type=finite_float, help="standard deviation of the yaw, deg")
    command("config", help="the daemon's effective configuration")
    add_goal_commands(command)
    keygen = command("keygen", help="write a CURVE key pair")
    keygen.add_argument("directory", metavar="DIR")
    keygen.add_argument("--name", default="client", help="file name of the pair (default client)")
    args = parser.parse_args(argv)
    if args.timeout_s <= 0:
        parser.error("--timeout-s must be > 0")
    return args


def run(args: argparse.Namespace) -> int:
    """The command; the client library's errors become robotctl's exit statuses (module doc)."""
    try:
        return _run(args)
    except SetupError as exc:
        raise CliError(str(exc)) from None
    except Refused as exc:
        raise CliError(str(exc), EXIT_FAILURE) from None
    except NoReply as exc:
        raise CliError(str(exc), EXIT_NO_DAEMON) from None


def _run(args: argparse.Namespace) -> int:
    if args.command == "keygen":
        return cmd_keygen(args)
    where = settings(args.config, args.endpoint, args.pub_endpoint, args.server_key, args.key, args.timeout_s)
    if args.command == "watch":
        from robotd.tools.robotctl_watch import watch

        return watch(where, args.for_s)
    goal = goal_from_args(args) if args.command in ("goal", "mission") else None  # bad input: before connecting
    client = Client(where)
    try:
        if args.command == "teleop":
            from robotd.tools.robotctl_teleop import teleop

            return teleop(client, args)
        if goal is not None:
            return run_goal(client, where, goal, args.no_wait)
        if args.command == "cancel":
            return cmd_cancel(client, args.goal_id)
        return cmd_status(client, args) if args.command == "status" else cmd_simple(client, args)
    finally:
        client.close()


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``robotctl``; returns the exit status."""
    return run_main(PROG, lambda: run(parse_args(argv)))


if __name__ == "__main__":
    sys.exit(main())
