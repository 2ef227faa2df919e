"""What `pip install .` puts into site-packages: the one ``robotd`` namespace, nothing else.

The source keeps drivers/, vision/, fusion/ and tools/ at the top of the repository (the layout shows
the data flow); pyproject.toml maps them into ``robotd.*``. These tests build the real wheel and
install it next to another distribution that ships a top-level ``tools`` package, as happens in a
shared environment.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SOURCE_PACKAGES = {"robotd": REPO / "robotd", "robotd.drivers": REPO / "drivers", "robotd.vision": REPO / "vision",
                   "robotd.fusion": REPO / "fusion", "robotd.tools": REPO / "tools"}


def _pip(*args: str, cwd: Path) -> None:
    result = subprocess.run([sys.executable, "-m", "pip", "--disable-pip-version-check", "-q", *args],
                            cwd=cwd, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.fixture(scope="module")
def robotd_wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    _pip("wheel", "--no-deps", "--no-build-isolation", "-w", str(out), str(REPO), cwd=out)
    (wheel,) = out.glob("robotd-*.whl")
    return wheel


def test_wheel_holds_only_the_robotd_namespace(robotd_wheel: Path) -> None:
    with zipfile.ZipFile(robotd_wheel) as wheel:
        top = {name.split("/")[0] for name in wheel.namelist()}
        names = set(wheel.namelist())
    name, version = robotd_wheel.name.split("-")[:2]
    assert top == {"robotd", f"{name}-{version}.dist-info"}
    # every package folder of the source is in the wheel, under its robotd.* name
    for package, folder in SOURCE_PACKAGES.items():
        for init in folder.rglob("__init__.py"):
            relative = init.parent.relative_to(folder)
            installed = "/".join([*package.split("."), *relative.parts, "__init__.py"])
            assert installed in names, f"{init} is not in the wheel as {installed}"


def test_installs_beside_another_distribution_with_a_tools_package(robotd_wheel: Path, tmp_path: Path) -> None:
    other = tmp_path / "other"
    (other / "tools").mkdir(parents=True)
    (other / "tools" / "__init__.py").write_text("OWNER = 'other'\n")
    (other / "pyproject.toml").write_text(textwrap.dedent("""\
        [build-system]
        requires = ["setuptools>=61"]
        build-backend = "setuptools.build_meta"
        [project]
        name = "other-tools"
        version = "1.0"
        [tool.setuptools]
        packages = ["tools"]
        """))
    site = tmp_path / "site-packages"
    _pip("install", "--no-deps", "--no-build-isolation", "--target", str(site), str(other), str(robotd_wheel),
         cwd=tmp_path)
    # bin/ holds the console scripts (robotd-replay, ...), dist-info folders the metadata
    packages = sorted(p.name for p in site.iterdir() if not p.name.endswith(".dist-info") and p.name != "bin")
    assert packages == ["robotd", "tools"]
    probe = ("import robotd.tools.replay_cli, robotd.vision.hough, robotd.drivers.mcu.link, robotd.fusion.estimator, tools;"
             "import robotd.vision; print(tools.OWNER, robotd.vision.__file__)")
    # -I would drop the dependencies' site-packages; PYTHONPATH puts the target first instead
    result = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, capture_output=True, text=True,
                            env={**os.environ, "PYTHONPATH": str(site)}, timeout=120)
    assert result.returncode == 0, result.stderr
    owner, vision_file = result.stdout.split()
    assert owner == "other"
    assert Path(vision_file).is_relative_to(site)
