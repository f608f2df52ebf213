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
