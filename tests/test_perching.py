"""The perch planner on the VPM: MPPI improves, the plan file round-trips, the policy tracks."""

import json
import math

import numpy as np
import pytest
from rerun.chunk import RrdReader
from typer.testing import CliRunner

from cli import app
from vpm_taichi import commands, scenarios
from vpm_taichi.glider import GliderParams
from vpm_taichi.model import Ring, VPMParams
from vpm_taichi.mppi import MPPIConfig
from vpm_taichi.perching import (
    PerchPlanner,
    PerchSettings,
    Plan,
    PolicySettings,
    RingEvent,
    position_error,
)
from vpm_taichi.rollout import Simulator

X0 = np.array([0.0, 0.0, 0.0, 0.0, 7.0, 0.0, 0.0])


def _make(samples=64, **mppi) -> PerchPlanner:
    sim = Simulator(GliderParams(), VPMParams(), 0.01)
    cfg = MPPIConfig(**{"samples": samples, "temperature": 0.05, "noise_std": 3.0, **mppi})
    return PerchPlanner(sim, PerchSettings(mppi=cfg, policy=PolicySettings(samples=64)))


def _pull_up(n=77):
    u = np.zeros(n)
    u[:15] = -4.0
    return u


def test_mppi_lowers_the_perch_cost_from_iteration_to_iteration():
    planner = _make()
    base = planner.sim.initial_state(X0)
    res = planner.mppi.optimize(_pull_up(), planner.costs(base, None), iterations=4)
    history = res.cost_history
    assert history[0] > 2.0  # the pull-up guess misses the perch
    assert all(b < a for a, b in zip(history[:4], history[1:5], strict=True)), history


def test_rollouts_inject_the_ring_at_its_step():
    planner = _make()
    base = planner.sim.initial_state(X0)
    ring = RingEvent(30, Ring((2.0, -1.0), math.pi / 2, 0.28, 7.5))
    u = np.tile(_pull_up(60), (2, 1))
    with_ring = planner.rollouts(base, u, ring)
    without = planner.rollouts(base, u, None)
    np.testing.assert_array_equal(with_ring.traj[:, :31], without.traj[:, :31])
    assert np.abs(with_ring.traj[:, -1] - without.traj[:, -1]).max() > 1e-3


def test_plan_tracks_its_nominal_and_round_trips(tmp_path):
    planner = _make()
    base = planner.sim.initial_state(X0)
    plan = planner.plan(base, _pull_up(), iterations=3)
    assert plan.x_nominal.shape == (78, 7) and plan.gains.shape == (77, 7)
    # The nominal is the rollout of ū itself (the elevator limits included).
    replay = planner.closed_loop(base, X0[None], None, plan.u_nominal).traj[0]
    np.testing.assert_allclose(replay, plan.x_nominal, atol=1e-9)
    # The LS-TVLQR policy pulls launches 0.3 m/s off towards the nominal's end point.
    x0 = np.tile(X0, (2, 1))
    x0[:, 4] += [-0.3, 0.3]
    open_loop = planner.closed_loop(base, x0, None, plan.u_nominal).traj
    closed = planner.closed_loop(base, x0, plan.feedback_law(), plan.u_nominal).traj
    end = plan.x_nominal[-1]
    assert np.all(position_error(closed, end) < position_error(open_loop, end))
    path = tmp_path / "p.npz"
    plan.save(path)
    back = Plan.load(path)
    np.testing.assert_array_equal(back.gains, plan.gains)
    np.testing.assert_array_equal(back.x_nominal, plan.x_nominal)
    assert back.cost_history == pytest.approx(plan.cost_history)


TINY = "planner: {samples: 32, horizon_steps: 40}\npolicy: {samples: 32}\n"


def test_a_zdot_sweep_holds_the_nominal_and_the_plans_own_error(tmp_path):
    mission = tmp_path / "m.yaml"
    mission.write_text(TINY)
    rep = commands.plan(
        str(mission),
        iterations=1,
        out=tmp_path / "p.npz",
        log=tmp_path / "p.rrd",
        figure=tmp_path / "s.png",
        sweep=True,
        sweep_states=("zdot",),
        sweep_points=3,
    )
    sw = rep.record["sweep"]
    # the default range is the nominal's initial ż (0) ± 1 m/s, the nominal in the middle
    assert sw["state"] == "zdot" and sw["z_dot"] == [-1.0, 0.0, 1.0]
    i = sw["z_dot"].index(0.0)
    own = rep.record["final_error"]["position_m"]  # the plan's nominal end
    for name, row in sw["policies"].items():
        assert row["position_error_m"][i] == pytest.approx(own, abs=1e-6), name
        assert row["tracking_error_m"][i] == pytest.approx(0.0, abs=1e-6), name
    # ... and the plan's own closed loop from there (one instance) gives that very row
    plan = Plan.load(tmp_path / "p.npz")
    m = commands.load(str(mission), {})
    planner = PerchPlanner(scenarios.simulator_for(m), m.perch_settings())
    base = planner.sim.initial_state(X0)
    alone = planner.closed_loop(base, X0[None], plan.feedback_law(), plan.u_nominal).traj
    assert position_error(alone, planner.target)[0] == pytest.approx(
        sw["policies"]["LS-TVLQR"]["position_error_m"][i], abs=1e-9
    )
    assert "sweep of initial ż over [-1, 1] m/s (3 points), closed loop:" in rep.lines
    assert "roa_z_dot" in sw["policies"]["FD-TVLQR"] and (tmp_path / "s.png").stat().st_size
    entities = {c.entity_path for c in RrdReader(tmp_path / "p.rrd").stream()}
    assert "/world/sweep_zdot/ls-tvlqr" in entities and "/world/sweep/ls-tvlqr" not in entities


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--sweep-state", "zeta"], "unknown state 'zeta'; one of xdot, zdot, theta, z"),
        (["--sweep-state", "z", "--sweep-range", "1,0"], "LO < HI"),
        (["--sweep-state", "z", "--sweep-range", "a"], "give LO,HI"),
        (["--sweep-state", "z", "--sweep-state", "theta", "--sweep-range", "0,1"], "one LO,HI"),
    ],
)
def test_a_bad_sweep_state_or_range_is_one_line(tmp_path, args, expected):
    mission = tmp_path / "m.yaml"
    mission.write_text(TINY)
    res = CliRunner().invoke(app, ["plan", "-m", str(mission), "--sweep", *args])
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], lines


def test_a_sweep_figure_that_cannot_be_written_is_refused_before_the_plan(tmp_path):
    """The folder exists but takes no file: the plan and the sweep ran, then a traceback.
    Now one line before any work, nothing written."""
    mission = tmp_path / "m.yaml"
    mission.write_text(TINY)
    out, log = tmp_path / "p.npz", tmp_path / "p.rrd"
    args = ["plan", "-m", str(mission), "--iterations", "1", "--out", str(out), "--log", str(log)]
    res = CliRunner().invoke(
        app, [*args, "--sweep", "--sweep-points", "3", "--figure", "/proc/sweep.png"]
    )
    assert res.exit_code == 1, res.output
    lines = [ln for ln in res.stderr.strip().splitlines() if not ln.startswith("[Taichi]")]
    assert len(lines) == 1 and lines[0].startswith("error: --figure /proc/sweep.png: cannot write")
    assert not out.exists() and not log.exists()


def test_vpm_plan_writes_plan_log_and_sweep(tmp_path):
    mission = tmp_path / "m.yaml"
    mission.write_text("planner:\n  samples: 32\npolicy:\n  samples: 32\n")
    out, log, js, fig = (tmp_path / n for n in ("p.npz", "p.rrd", "p.json", "s.png"))
    res = CliRunner().invoke(
        app,
        [
            "plan",
            "-m",
            str(mission),
            "--iterations",
            "2",
            "--out",
            str(out),
            "--log",
            str(log),
            "--json",
            str(js),
            "--sweep",
            "--sweep-points",
            "3",
            "--figure",
            str(fig),
        ],
    )
    assert res.exit_code == 0, res.stderr
    summary = json.loads(js.read_text())
    assert len(summary["cost_history"]) == 4 and summary["final_error"]["position_m"] > 0
    assert set(summary["sweep"]["policies"]) == {"open loop", "LS-TVLQR", "FD-TVLQR"}
    assert summary["sweep"]["state"] == "xdot" and "sweeps" not in summary  # one slice
    assert Plan.load(out).gains.shape == (77, 7)
    assert fig.stat().st_size > 10_000
    entities = {c.entity_path for c in RrdReader(log).stream()}
    assert {"/world/plan/samples", "/world/plan/nominal", "/plots/plan/cost"} <= entities
    assert "/world/sweep/ls-tvlqr" in entities
    # The plan flies in `vpm simulate`, closed loop, and refuses a time step it was not made for.
    sim_js = tmp_path / "s.json"
    res = CliRunner().invoke(
        app,
        ["simulate", "--plan", str(out), "--out", str(tmp_path / "s.rrd"), "--json", str(sim_js)],
    )
    assert res.exit_code == 0, res.stderr
    assert "closed loop" in res.stdout and json.loads(sim_js.read_text())["steps"] == 77
    res = CliRunner().invoke(app, ["simulate", "--plan", str(out), "--dt", "0.005"])
    assert res.exit_code == 2 and "dt" in res.stderr


def test_a_plan_that_is_not_finite_is_refused_not_saved(tmp_path):
    """g = 1e9 m/s² (in range, not flyable): the rollouts diverge. It was saved with exit 0
    and a NaN final state, for `vpm fly` and `vpm simulate --plan` to refuse later."""
    mission = tmp_path / "m.yaml"
    mission.write_text(TINY + "glider: {gravity: 1.0e9}\n")
    out = tmp_path / "p.npz"
    res = CliRunner().invoke(
        app, ["plan", "-m", str(mission), "--iterations", "1", "--out", str(out)]
    )
    assert res.exit_code == 2, res.output
    assert "the plan is not finite" in res.stderr.strip().splitlines()[-1]
    assert not out.exists()


def test_a_plan_that_cannot_fit_in_memory_is_refused_before_it_starts(tmp_path):
    """65 536 samples × 10 000 steps: MPPI alone would keep 65 536 × 10 001 inputs per
    iteration (5 GB each); it ran for minutes and failed allocating."""
    mission = tmp_path / "m.yaml"
    mission.write_text("planner: {samples: 65536, horizon_steps: 10000}\n")
    res = CliRunner().invoke(app, ["plan", "-m", str(mission), "--out", str(tmp_path / "p.npz")])
    assert res.exit_code == 2, res.output
    assert "GiB available" in res.stderr.strip().splitlines()[-1]
