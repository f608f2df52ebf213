"""The command functions called directly, without Typer: result objects, not printed text."""

from pathlib import Path

import numpy as np
import pytest

from vpm_taichi import commands
from vpm_taichi.commands import CommandError


def test_simulate_returns_its_summary_and_log(tmp_path):
    out = tmp_path / "run.rrd"
    seen = []
    res = commands.simulate(
        "perch.yaml", steps=20, out=out, precision="f64", progress=lambda k, n: seen.append(n)
    )
    js = res.to_json()
    assert js["steps"] == 20 and js["log"] == str(out) and out.stat().st_size > 0
    assert np.isfinite(js["final_state"]).all() and not res.diverged
    assert seen and set(seen) == {20}
    assert res.summary().startswith("glider: 20 steps of ") and str(out) in res.summary()


def test_a_users_error_is_a_command_error_with_its_exit_code(tmp_path):
    with pytest.raises(CommandError) as err:
        commands.simulate("perch.yaml", speed=-1.0, out=tmp_path / "r.rrd")
    assert err.value.code == 2 and "--speed" in err.value.message
    with pytest.raises(CommandError, match="not shipped"):
        commands.show_mission("nope")


def test_missions_list_and_show():
    names = commands.list_missions().to_json()["missions"]
    assert "perch.yaml" in names
    shown = commands.show_mission("perch")
    assert isinstance(shown.path, Path) and shown.summary() == shown.path.read_text()
