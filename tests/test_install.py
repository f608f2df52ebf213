"""The package once installed: a wheel built from this tree, installed into a fresh venv, runs
`vpm simulate --mission perch.yaml` from a folder that is not the source tree."""

import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _run(cmd: list[str], cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_wheel_installs_and_flies_the_shipped_mission_from_any_folder(tmp_path):
    if shutil.which("pip", path=str(Path(sys.executable).parent)) is None:
        pytest.skip("no pip beside this interpreter: the build tool is missing")
    # Build from a clean copy: an in-tree build/ would leave stale modules for later wheels.
    src = tmp_path / "src"
    skip = (".venv", "venv", "build", "*.egg-info", "logs", ".git", "__pycache__", ".*_cache")
    shutil.copytree(ROOT, src, symlinks=True, ignore=shutil.ignore_patterns(*skip, ".hypothesis"))
    built = _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(src)],
        tmp_path,
    )
    wheels = list(tmp_path.glob("vpm-*.whl"))
    assert built.returncode == 0 and wheels, built.stderr[-2000:]
    with zipfile.ZipFile(wheels[0]) as whl:  # the fast pair helper and its source
        assert {"vpm_taichi/pair_kernel.bc", "vpm_taichi/pair_kernel.ll"} <= set(whl.namelist())
    env_dir = tmp_path / "fresh"
    venv.create(env_dir, with_pip=False)
    py = env_dir / "bin" / "python"
    # Install the wheel alone; its dependencies come from this venv (no network needed).
    installed = _run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "-q"]
        + [str(wheels[0])],
        tmp_path,
    )
    assert installed.returncode == 0, installed.stderr[-2000:]
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": sysconfig.get_paths()["purelib"]}
    env.pop("VIRTUAL_ENV", None)
    where = _run([str(py), "-c", "import cli, vpm_taichi; print(vpm_taichi.__file__)"], work, env)
    assert str(env_dir) in where.stdout, where.stdout + where.stderr  # not the source tree
    vpm = str(env_dir / "bin" / "vpm")
    listed = _run([vpm, "missions"], work, env)
    assert listed.returncode == 0 and "perch.yaml" in listed.stdout.split(), listed.stderr
    run = _run([vpm, "simulate", "--mission", "perch.yaml", "--steps", "5"], work, env)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    logs = list((work / "logs").glob("simulate-*.rrd"))
    assert len(logs) == 1 and logs[0].stat().st_size > 0
