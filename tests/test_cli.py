"""`vpm simulate` end to end: exit codes, the .rrd it writes, and user errors."""

import json

import numpy as np
import pytest
from rerun.chunk import RrdReader
from typer.testing import CliRunner

from cli import app

runner = CliRunner()


def _columns(path, entity, component):
    """All values of `component` logged on `entity` in the recording at `path`."""
    rows = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        if component in batch.schema.names:
            rows.extend(batch.column(component).to_pylist())
    return rows


def test_simulate_writes_wake_and_forces(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out, js = tmp_path / "run.rrd", tmp_path / "run.json"
    res = runner.invoke(
        app,
        [
            "simulate",
            "-m",
            "perch_disturbed.yaml",
            "--steps",
            "60",
            "--out",
            str(out),
            "--json",
            str(js),
        ],
    )
    assert res.exit_code == 0, res.stderr
    assert f"rerun {out}" in res.stdout
    summary = json.loads(js.read_text())
    assert summary["steps"] == 60 and summary["disturbance_gamma"] > 0
    assert summary["max_abs_total_circulation"] < 1e-9
    wake = _columns(out, "/world/wake", "Points3D:positions")
    assert len(wake) == 60 and len(wake[-1]) == summary["final_wake_particles"] > 10
    force = _columns(out, "/plots/force/normal", "Scalars:scalars")
    assert len(force) == 60 and np.isfinite(np.concatenate(force)).all()
    assert max(abs(np.concatenate(force))) > 0.1
    assert len(_columns(out, "/world/disturbance", "Points3D:positions")) > 0


def test_simulate_prescribed_impulsive_start(tmp_path):
    out = tmp_path / "imp.rrd"
    res = runner.invoke(
        app,
        [
            "simulate",
            "--motion",
            "impulsive",
            "--alpha-deg",
            "25",
            "--steps",
            "30",
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.stderr
    shed = np.concatenate(_columns(out, "/plots/lev_shedding", "Scalars:scalars"))
    assert shed[5:].all()  # 25° > α_crit: shed once the circulation has built up


@pytest.mark.parametrize(
    "text, expected",
    [
        ("model: [1, 2\n", "is not valid YAML"),
        ("model:\n  bogus: 3\n", "model.bogus: unknown key"),
        ("simulation:\n  dt: -0.01\n", "simulation.dt:"),
    ],
)
def test_bad_mission_exits_2_with_one_line(tmp_path, text, expected):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    res = runner.invoke(app, ["simulate", "-m", str(p), "--out", str(tmp_path / "x.rrd")])
    assert res.exit_code == 2
    assert expected in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr
    assert not (tmp_path / "x.rrd").exists()


def test_negative_dt_option_exits_2(tmp_path):
    res = runner.invoke(app, ["simulate", "--dt", "-0.01", "--out", str(tmp_path / "x.rrd")])
    assert res.exit_code == 2
    assert "simulation.dt" in res.stderr and "Traceback" not in res.stderr


def _one_line_error(res, code=2):
    assert res.exit_code == code, res.stdout + res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
    return res.stderr.strip()


def test_log_path_that_is_a_folder_is_one_line(tmp_path):
    res = runner.invoke(app, ["simulate", "--steps", "3", "--out", str(tmp_path)])
    assert "--out" in _one_line_error(res) and "is a folder" in res.stderr
    res = runner.invoke(app, ["plan", "--log", str(tmp_path)])
    assert "--log" in _one_line_error(res) and "is a folder" in res.stderr


def test_truncated_plan_file_is_one_line(tmp_path):
    from vpm_taichi.perching import Plan

    plan = Plan(0.01, np.zeros((4, 7)), np.zeros(3), np.zeros((3, 7)), np.zeros(3), [1.0], {}, {})
    good = tmp_path / "p.npz"
    plan.save(good)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    res = runner.invoke(app, ["simulate", "--plan", str(cut), "--out", str(tmp_path / "x.rrd")])
    assert "not a readable plan file" in _one_line_error(res)
    assert not (tmp_path / "x.rrd").exists()


def test_the_error_names_the_option_at_fault():
    res = runner.invoke(app, ["simulate", "--steps", "0", "--dt", "0.01"])
    assert _one_line_error(res).startswith("error: option --steps 0: simulation.steps:")


def test_negative_seed_is_refused_before_planning():
    res = runner.invoke(app, ["fly", "--seed", "-1", "--fast"])
    assert res.exit_code == 2 and "--seed" in res.stderr and "planning" not in res.stderr


def test_units_in_help_survive_rich_formatting():
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "TYPER_USE_RICH"}
    out = subprocess.run(
        [sys.executable, "-m", "cli", "simulate", "--help"],
        capture_output=True,
        text=True,
        env={**env, "COLUMNS": "160"},
        cwd=str(__import__("pathlib").Path(__file__).resolve().parent.parent),
    ).stdout
    assert "Time step [s]" in out and "speed [m/s]" in out


def test_missions_lists_and_shows_the_shipped_missions():
    from vpm_taichi.missions import MISSIONS_DIR

    res = runner.invoke(app, ["missions"])
    assert res.exit_code == 0 and "perch_disturbed.yaml" in res.stdout.split()
    res = runner.invoke(app, ["missions", "show", "perch"])
    assert res.exit_code == 0 and res.stdout == (MISSIONS_DIR / "perch.yaml").read_text()
    res = runner.invoke(app, ["missions", "show", "nope.yaml"])
    assert res.exit_code == 2 and "not shipped" in res.stderr


def test_two_runs_in_one_second_get_their_own_logs():
    from vpm_taichi.commands import default_log

    assert default_log("simulate") != default_log("simulate")
