"""The systemd files under systemd/: the unit verifies clean and scores "OK", the user is created.

``systemd-analyze verify`` exits 0 on an unknown key or a bad value (it only prints a warning), so
the test fails on any line it prints. verify also insists that ExecStart's program exists and is
executable, and the unit names the install location of docs/deploy.md (/opt/robotd/venv), which a
test machine lacks: the test verifies a copy of the unit, identical except that the ExecStart
program is this test's Python interpreter (the arguments stay). ``systemd-analyze security
--offline=yes`` scores the unit file itself, no running systemd needed.

The tools come with Debian's ``systemd`` package (``.ci/run`` installs it on CI); without them
these tests skip, saying so.
"""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
UNIT = REPO_ROOT / "systemd" / "robotd.service"
SYSUSERS = REPO_ROOT / "systemd" / "robotd.sysusers"
UDEV_RULES = REPO_ROOT / "systemd" / "90-robotd.rules"
DEPLOY_DOC = REPO_ROOT / "docs" / "deploy.md"
INSTALLED_PROGRAM = "/opt/robotd/venv/bin/robotd"
MAX_EXPOSURE = 2.5  # systemd-analyze's "OK" band


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.skip(f"{name} not found: it comes with Debian's systemd package (apt-get install systemd; .ci/run installs it)")
    return path


def _settings(text: str) -> list[tuple[str, str]]:
    """(key, value) of every assignment in a unit file, in order, comments and sections left out."""
    pairs = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith(("#", ";", "[")):
            key, _, value = line.partition("=")
            pairs.append((key.strip(), value.strip()))
    return pairs


def _values(key: str) -> list[str]:
    return [value for name, value in _settings(UNIT.read_text()) if name == key]


@pytest.fixture
def verifiable_unit(tmp_path: Path) -> Path:
    """A copy of the unit named robotd.service whose ExecStart program exists (see the module doc)."""
    text = UNIT.read_text()
    assert f"ExecStart={INSTALLED_PROGRAM} " in text
    copy = tmp_path / "robotd.service"
    copy.write_text(text.replace(f"ExecStart={INSTALLED_PROGRAM} ", f"ExecStart={sys.executable} "))
    return copy


def test_unit_verifies_without_a_single_message(verifiable_unit: Path):
    analyze = _tool("systemd-analyze")
    result = subprocess.run([analyze, "verify", "--man=no", "--recursive-errors=no", str(verifiable_unit)],
                            capture_output=True, text=True, timeout=120, cwd=verifiable_unit.parent)
    printed = (result.stdout + result.stderr).strip()
    assert result.returncode == 0 and printed == "", f"systemd-analyze verify (exit {result.returncode}):\n{printed}"


def test_verify_catches_what_it_only_warns_about(verifiable_unit: Path):
    """The check above can fail: a misspelt key is "ignoring" (exit 0 by default), but printed."""
    analyze = _tool("systemd-analyze")
    verifiable_unit.write_text(verifiable_unit.read_text().replace("NoNewPrivileges=yes", "NoNewPrivilege=yes"))
    result = subprocess.run([analyze, "verify", "--man=no", "--recursive-errors=no", str(verifiable_unit)],
                            capture_output=True, text=True, timeout=120, cwd=verifiable_unit.parent)
    assert "Unknown key 'NoNewPrivilege'" in result.stdout + result.stderr


def test_security_exposure_is_ok(verifiable_unit: Path):
    analyze = _tool("systemd-analyze")
    result = subprocess.run([analyze, "security", "--offline=yes", "--no-pager", str(verifiable_unit)],
                            capture_output=True, text=True, timeout=120, cwd=verifiable_unit.parent)
    match = re.search(r"Overall exposure level for robotd\.service: (\d+(?:\.\d+)?) (\w+)", result.stdout)
    assert match, f"no exposure figure in systemd-analyze security output:\n{result.stdout}\n{result.stderr}"
    exposure = float(match.group(1))
    open_items = "\n".join(line for line in result.stdout.splitlines() if line.startswith("✗"))
    assert exposure <= MAX_EXPOSURE and match.group(2) == "OK", f"exposure {exposure} {match.group(2)}:\n{open_items}"


@pytest.mark.parametrize("setting", [
    "MemoryDenyWriteExecute=yes",  # numba's LLVM JIT needs writable+executable memory
    "PrivateUsers=yes",            # hides the dialout/video groups: devices unreadable
    "PrivateDevices=yes",          # no /dev/ttyACM*, /dev/video*
    "DynamicUser=yes",             # no fixed uid for the device groups and the kept logs
    "ProcSubset=pid",              # LLVM reads /proc/cpuinfo
])
def test_no_setting_that_breaks_robotd(setting: str):
    key, value = setting.split("=")
    assert value not in _values(key), f"{setting} breaks robotd (see the comment in the unit)"


def test_unit_matches_the_daemon_and_its_devices():
    """Type=notify from the main process, the watchdog, and access to exactly the robot's devices."""
    assert _values("Type") == ["notify"] and _values("NotifyAccess") == ["main"]
    assert _values("WatchdogSec") and _values("Restart") == ["on-failure"]
    assert _values("DevicePolicy") == ["closed"]
    assert sorted(_values("DeviceAllow")) == ["char-ttyACM rw", "char-ttyUSB rw", "char-video4linux rw"]
    assert _values("CacheDirectory") == ["robotd"]
    assert _values("Environment") == ["NUMBA_CACHE_DIR=%C/robotd/numba"]  # under CacheDirectory=
    assert INSTALLED_PROGRAM in DEPLOY_DOC.read_text()


def test_unit_user_and_groups_are_the_ones_sysusers_and_udev_set_up():
    sysusers = [line.split() for line in SYSUSERS.read_text().splitlines() if line and not line.startswith("#")]
    users = {fields[1] for fields in sysusers if fields[0] == "u"}
    memberships = {fields[2] for fields in sysusers if fields[0] == "m" and fields[1] in users}
    assert _values("User") == ["robotd"] and "robotd" in users
    assert set(_values("SupplementaryGroups")[0].split()) == memberships == {"dialout", "video"}
    udev_groups = set(re.findall(r'GROUP="(\w+)"', UDEV_RULES.read_text()))
    assert udev_groups == memberships


def test_sysusers_creates_the_user_in_the_existing_device_groups(tmp_path: Path):
    """On Debian dialout (20) and video (44) exist: robotd joins them, with its home for the logs."""
    sysusers = _tool("systemd-sysusers")
    etc = tmp_path / "etc"
    etc.mkdir()
    (etc / "passwd").write_text("root:x:0:0:root:/root:/bin/sh\n")
    (etc / "group").write_text("root:x:0:\ndialout:x:20:\nvideo:x:44:\n")
    subprocess.run([sysusers, f"--root={tmp_path}", str(SYSUSERS)], capture_output=True, text=True, timeout=60, check=True)
    passwd = {line.split(":")[0]: line.split(":") for line in (etc / "passwd").read_text().splitlines()}
    groups = {line.split(":")[0]: line.split(":") for line in (etc / "group").read_text().splitlines()}
    assert passwd["robotd"][5] == "/var/lib/robotd"  # = StateDirectory=robotd
    assert passwd["robotd"][6].endswith("nologin")
    assert groups["dialout"][2] == "20" and groups["dialout"][3] == "robotd"
    assert groups["video"][2] == "44" and groups["video"][3] == "robotd"
