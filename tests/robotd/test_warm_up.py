"""The daemon's warm-up reaches every kernel a live run uses: after it, nothing compiles or loads.

A kernel first compiled by a live frame holds the vision thread, and with it the event loop, for
seconds on a cold cache (a CI run lost 4.7 s of fused poses in a turn that way). Each check runs
``warm_up_sweep.py`` in a fresh interpreter (kernels stay compiled for an interpreter's life, so in
pytest's own the other tests would have compiled them), for lenses of each model the calibration
accepts, and on the York Urban photographs when they are present.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from robotd.vision.jit import compiled_signatures, new_kernels, njit_cached

SWEEP = Path(__file__).with_name("warm_up_sweep.py")


def _late_kernels(*args: str) -> dict:
    done = subprocess.run([sys.executable, str(SWEEP), *args], capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("lens", ["plumb_bob", "pinhole", "equidistant"])
def test_nothing_compiles_after_the_warm_up_on_rendered_frames(lens):
    result = _late_kernels(lens)
    assert result["frames"] == 288
    assert result["late_kernels"] == [], f"the warm-up does not reach: {result['late_kernels']}"


def test_nothing_compiles_after_the_warm_up_on_photographs(yud_dir):
    result = _late_kernels("yud", str(yud_dir))
    assert result["frames"] == 288 + 51
    assert result["late_kernels"] == [], f"the warm-up does not reach: {result['late_kernels']}"


@njit_cached
def _kernel_for_this_test(x):
    return x + 1.0


def test_new_kernels_names_a_kernel_first_called_after_the_snapshot():
    before = compiled_signatures()
    assert before[f"{__name__}._kernel_for_this_test"] == 0
    _kernel_for_this_test(1.0)
    assert new_kernels(before) == [f"{__name__}._kernel_for_this_test"]
    assert new_kernels(compiled_signatures()) == []


def test_the_warm_up_command_names_a_bad_config_file(tmp_path):
    bad = tmp_path / "robot.yaml"
    bad.write_text("robot: {wheel_radius_m: -1}\n")
    done = subprocess.run([sys.executable, "-m", "robotd.warm_up", "--config", str(bad)], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert str(bad) in done.stderr, done.stderr
