"""Hostile and odd config / camera_info files through the real tools (robotd-vision, robotd-replay,
robotd-sim and the daemon's robotd --check-config as subprocesses): a one-line error naming the file and key, exit status 2, no
traceback, bounded time, inputs untouched; and the odd-but-fine files (dates, 1e-5) accepted."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from robotd.logfile import LogReader

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "robotd.example.yaml"
TOOLS = {"vision": "robotd.tools.vision_cli", "replay": "robotd.tools.replay_cli", "sim": "robotd.tools.sim_cli",
         "daemon": "robotd.cli"}
CAMERA_INFO = """image_width: 640
image_height: 480
camera_name: test
camera_matrix: {rows: 3, cols: 3, data: [500.0, 0.0, 319.5, 0.0, 500.0, 239.5, 0.0, 0.0, 1.0]}
distortion_model: plumb_bob
distortion_coefficients: {rows: 1, cols: 5, data: [-0.1, 0.01, 0.0, 0.0, 0.0]}
"""


def billion_laughs(levels: int = 9) -> str:
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]")
    return "\n".join(lines) + "\n"


# (file content, what the one-line error must say); {name} is the hostile file's name
HOSTILE = {
    "bomb": (billion_laughs(), "{name}: the document expands to more than 10000 nodes or 4 MiB of text by key 'a3["),
    "recursive": ("a: &x [1, *x]\n", "{name}: key 'a[1]' (line 1) is an alias of a collection it is inside"),
    "deep": ("[" * 100_000, "(line 1) is nested deeper than 32 levels"),
    "png": (b"\x89PNG\r\n\x1a\n" + bytes(200), "{name}: is a PNG image"),
    "utf16": (CAMERA_INFO.encode("utf-16"), "{name}: is UTF-16 text"),
    "latin1": ((CAMERA_INFO + "# caméra\n").encode("latin-1"), "{name}: is not UTF-8 text (byte 0xe9 on line 7)"),
    "binary_tag": ("image_width: !!binary aGVsbG8=\n", "{name}: key 'image_width' (line 1) has the tag !!binary"),
    "set_tag": ("image_width: !!set {a, b}\n", "{name}: key 'image_width' (line 1) has the tag !!set"),
}
# camera_info files that parse but must be refused, with the key (and the numbers) in the message
BAD_CALIBRATIONS = {
    "misspelt": (CAMERA_INFO.replace("distortion_coefficients", "distortion_coefficents"),
                 "unknown key 'distortion_coefficents' (did you mean 'distortion_coefficients'?)"),
    "missing": ("\n".join(CAMERA_INFO.splitlines()[:-1]) + "\n", "key 'distortion_coefficients' is missing"),
    "huge_focal": (CAMERA_INFO.replace("500.0, 0.0, 319.5, 0.0, 500.0", "1e300, 0.0, 319.5, 0.0, 1e300"),
                   "camera_matrix fx = 1e+300 px is outside 0.05..100 x the image's longer side 640 px"),
    "centre_outside": (CAMERA_INFO.replace("319.5, 0.0, 500.0, 239.5", "319.5, 0.0, 500.0, 900.0"),
                       "principal point cy = 900 px is outside the image (-0.5..479.5)"),
    "model": (CAMERA_INFO.replace("plumb_bob", "kannala_brandt"),
              "key 'distortion_model' is 'kannala_brandt'; supported: plumb_bob, rational_polynomial, equidistant"),
}
BAD_KEYS = {
    ("vision", "tile_px", 1000): "vision.tile_px must be within [8, 128], got 1000",
    ("vision", "n_theta", 100_000_000): "vision.n_theta must be within [8, 1024], got 100000000",
    ("fusion", "max_history_samples", 10**12): "fusion.max_history_samples must be within [2, 100000], got 1000000000000",
    ("fusion", "tick_modulus", 2**63 + 1): "fusion.tick_modulus must be within [2, 9223372036854775808]",
    ("fusion", "tick_modulus", 2**70): "key 'fusion.tick_modulus' (line ",
    ("corridor", "width_m", 1e300): "corridor.width_m must be within [0.3, 100], got 1e+300",
    ("camera", "fps", 1e-300): "camera.fps must be within [0.1, 1000], got 1e-300",
}


def run_tool(tool: str, *args, cwd: Path) -> subprocess.CompletedProcess:
    args = tuple(str(arg).replace("{cwd}", str(cwd)) for arg in args)
    return subprocess.run([sys.executable, "-m", TOOLS[tool], *args], cwd=cwd, capture_output=True,
                          text=True, timeout=180)


def tool_args(tool: str, flag: str, name: str) -> list[str]:
    """Arguments that make each tool read ``name`` as its camera_info (--camera) or config (--config)."""
    if tool == "vision":
        return ["frame.png", flag, name]
    if tool == "replay":
        return ["input.jsonl", "--config", name]
    if tool == "daemon":
        return ["--check-config", name]
    return ["--config", name, "--camera-endpoint", "ipc://{cwd}/sim.sock"]


@pytest.fixture
def workdir(tmp_path: Path) -> Path:
    (tmp_path / "camera_info.yaml").write_text(CAMERA_INFO)
    (tmp_path / "robotd.yaml").write_text(EXAMPLE.read_text())
    (tmp_path / "input.jsonl").write_text('{"topic": "encoder", "t": 0.0, "left": 0, "right": 0}\n'
                                          '{"topic": "encoder", "t": 0.005, "left": 3, "right": 3}\n')
    (tmp_path / "frame.png").write_bytes(b"not needed: the calibration is refused first")
    return tmp_path


def write(path: Path, content: str | bytes) -> str:
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return hashlib.sha256(path.read_bytes()).hexdigest()


def assert_one_line_refusal(result: subprocess.CompletedProcess, *fragments: str) -> None:
    assert result.returncode == 2, (result.returncode, result.stderr)
    assert "Traceback" not in result.stderr and "Error:" not in result.stderr, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and len(lines[0]) < 400, result.stderr
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])


@pytest.mark.parametrize("kind", sorted(HOSTILE))
def test_hostile_camera_info_through_robotd_vision(workdir, kind):
    content, message = HOSTILE[kind]
    digest = write(workdir / "hostile.yaml", content)
    result = run_tool("vision", *tool_args("vision", "--camera", "hostile.yaml"), cwd=workdir)
    assert_one_line_refusal(result, message.format(name="hostile.yaml"))
    assert hashlib.sha256((workdir / "hostile.yaml").read_bytes()).hexdigest() == digest


@pytest.mark.parametrize("tool", ["vision", "replay", "sim", "daemon"])
@pytest.mark.parametrize("kind", ["bomb", "recursive", "png", "utf16", "latin1", "set_tag"])
def test_hostile_config_through_every_tool(workdir, tool, kind):
    content, message = HOSTILE[kind]
    digest = write(workdir / "hostile.yaml", content)
    result = run_tool(tool, *tool_args(tool, "--config", "hostile.yaml"), cwd=workdir)
    assert_one_line_refusal(result, message.format(name="hostile.yaml"))
    assert hashlib.sha256((workdir / "hostile.yaml").read_bytes()).hexdigest() == digest
    assert sorted(p.name for p in workdir.iterdir()) == sorted(
        ["camera_info.yaml", "robotd.yaml", "input.jsonl", "frame.png", "hostile.yaml"])   # nothing left behind


@pytest.mark.parametrize("tool", ["vision", "replay", "sim", "daemon"])
@pytest.mark.parametrize("kind", ["bomb", "latin1", "misspelt", "huge_focal"])
def test_hostile_calibration_named_by_a_config_through_every_tool(workdir, tool, kind):
    content, message = {**HOSTILE, **BAD_CALIBRATIONS}[kind]
    write(workdir / "camera_info.yaml", content)
    result = run_tool(tool, *tool_args(tool, "--config", "robotd.yaml"), cwd=workdir)
    assert_one_line_refusal(result, "robotd.yaml: camera.calibration: ", "camera_info.yaml",
                            message.format(name="camera_info.yaml").removeprefix("camera_info.yaml"))


@pytest.mark.parametrize("kind", sorted(BAD_CALIBRATIONS))
def test_calibrations_that_parse_but_cannot_be_a_camera(workdir, kind):
    content, message = BAD_CALIBRATIONS[kind]
    write(workdir / "cam.yaml", content)
    result = run_tool("vision", *tool_args("vision", "--camera", "cam.yaml"), cwd=workdir)
    assert_one_line_refusal(result, "cam.yaml: ", message)


@pytest.mark.parametrize("tool", ["replay", "sim", "daemon"])
@pytest.mark.parametrize("section,key,value", sorted(BAD_KEYS))
def test_values_that_would_crash_later_are_refused_naming_file_and_key(workdir, tool, section, key, value):
    data = yaml.safe_load(EXAMPLE.read_text())
    data[section][key] = value
    (workdir / "robotd.yaml").write_text(yaml.safe_dump(data))
    result = run_tool(tool, *tool_args(tool, "--config", "robotd.yaml"), cwd=workdir)
    assert_one_line_refusal(result, "robotd.yaml: " + BAD_KEYS[(section, key, value)])


def test_dates_and_exponents_are_fine_and_the_replayed_log_holds_them(workdir):
    """A calibration_date (YAML 1.1 would make it a date object) and 1e-5 (a string to YAML 1.1)."""
    write(workdir / "camera_info.yaml", CAMERA_INFO + "calibration_date: 2024-03-01\n")
    text = EXAMPLE.read_text().replace("wheel_noise_m2_per_m: 1.0e-5", "wheel_noise_m2_per_m: 1e-5")
    assert "wheel_noise_m2_per_m: 1e-5" in text
    (workdir / "robotd.yaml").write_text(text)
    result = run_tool("replay", "input.jsonl", "--config", "robotd.yaml", "-o", "out.log", cwd=workdir)
    assert result.returncode == 0, result.stderr
    with LogReader(workdir / "out.log") as log:
        config = log.header["config"]
    assert config["camera"]["calibration"]["calibration_date"] == "2024-03-01"
    assert config["fusion"]["wheel_noise_m2_per_m"] == 1e-5
