"""A wheel of the project carries what an installed station reads: the built-in protocols
and the LWR URDFs (package data), and works outside the source checkout."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The project built as a wheel (as ``pip install .`` builds it: the build backend
    named in pyproject.toml, from the package registry or pip's cache) and unpacked into
    a folder with ``pip install --target``. It is built from a copy of the checkout, so
    no ``build/`` folder is left in it (a stale one would leak old files into wheels)."""
    out = tmp_path_factory.mktemp("wheel")
    src = out / "src"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "*.egg-info", "__pycache__", ".pytest_cache", "*.db*",
        "results", "out"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(out),
                    str(src)], check=True, capture_output=True, timeout=300)
    wheel = next(out.glob("station-*.whl"))
    target = out / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target",
                    str(target), str(wheel)], check=True, capture_output=True, timeout=300)
    return wheel, target


@pytest.mark.slow
def test_the_wheel_holds_the_protocols_and_the_urdfs(installed):
    wheel, _ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    for p in (REPO / "protocols").glob("*.toml"):
        assert f"station/protocol/builtin/{p.name}" in names
    for u in (REPO / "assets" / "lwr_urdf").glob("*.urdf"):
        assert f"station/robot/lwr_urdf/{u.name}" in names


@pytest.mark.slow
def test_an_installed_station_finds_its_protocols_and_robot(installed, tmp_path):
    _, target = installed
    probe = (
        "import station, station.robot.urdf as u, station.protocol.load as pl\n"
        "from station.robot.urdf import load_urdf\n"
        "print(station.__file__)\n"
        "print(u.ASSET_DIR)\n"
        "print(pl.list_builtin())\n"
        "print(len(load_urdf(build_scene_graph=False).actuated_joint_names))\n")
    env = {**os.environ, "PYTHONPATH": str(target)}
    out = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, check=True,
                         capture_output=True, text=True, timeout=120).stdout.splitlines()
    assert out[0].startswith(str(target))  # the installed copy, not the checkout
    assert out[1] == str(target / "station" / "robot" / "lwr_urdf")
    assert out[2] == "['demo', 'dyad_obstacle', 'hrc_obstacle']"
    assert out[3] == "14"
