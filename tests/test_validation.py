"""`vpm validate`: the theory table, differentiation, CSV checks, and SITL flight replay."""

import json

import numpy as np
import pytest
from scipy.signal import savgol_coeffs, savgol_filter
from typer.testing import CliRunner

from cli import app
from vpm_taichi import theory
from vpm_taichi.flightcheck import FlightDataError, read_csv, savgol


def test_theodorsen_and_wagner_references():
    c = theory.theodorsen(np.array([1e-6, 0.5, 50.0]))
    assert c[0] == pytest.approx(1.0, abs=1e-3) and c[2].real == pytest.approx(0.5, abs=0.01)
    assert c[1] == pytest.approx(0.5979 - 0.1507j, abs=1e-3)  # tabulated C(0.5)
    # Wagner from C(k) against its tabulated values (Bisplinghoff, Ashley & Halfman).
    for s, phi in ((2, 0.6693), (10, 0.8750), (50, 0.9768)):
        assert theory.wagner(s) == pytest.approx(phi, abs=2e-4)
    # Quasi-steady limits: plunge → −2πik, pitch → 2π.
    assert theory.plunge_lift(1e-4) == pytest.approx(-2j * np.pi * 1e-4, rel=1e-2)
    assert theory.pitch_lift(1e-6) == pytest.approx(2 * np.pi, rel=1e-4)


def test_vpm_validate_theory_passes_every_case(tmp_path):
    js = tmp_path / "t.json"
    res = CliRunner().invoke(app, ["validate", "theory", "--out", str(tmp_path), "--json", str(js)])
    assert res.exit_code == 0, res.stdout + res.stderr
    rows = json.loads(js.read_text())
    assert len(rows) >= 25 and all(r["ok"] for r in rows if r["gate"])
    cases = {r["case"].split(",")[0].split(" (")[0] for r in rows}
    assert {"Wagner", "Theodorsen plunge", "Theodorsen pitch", "Kelvin"} <= cases
    # The planner's operating point is checked, not only U·Δt/c = 0.05.
    op = [r for r in rows if r["case"].startswith("operating point U·Δt/c=0.47")]
    assert len(op) == 12 and all(r["gate"] for r in op)
    # Δt convergence: the ring's impulse (both rings, mean over 9 aims), the open-loop perch
    # and its free flight with the Kelvin ring are checked; the paper's pair is reported.
    conv = [r for r in rows if r["case"].startswith("Δt convergence")]
    impulse = [r for r in conv if "ring impulse" in r["case"]]
    assert len(impulse) == 4 and all(r["gate"] for r in impulse)
    kelvin = [r for r in conv if "open-loop perch + Kelvin" in r["case"]]
    assert len(kelvin) == 2 and all(r["gate"] for r in kelvin)
    alone = [r for r in conv if r["case"] == "Δt convergence, open-loop perch"]
    assert len(alone) == 2 and all(r["gate"] for r in alone)
    assert (tmp_path / "theory-wagner.png").exists()


def test_savitzky_golay_recovers_acceleration_under_mocap_noise():
    """x = A sin(ωt) at 120 Hz with σ = 0.5 mm noise, window-15 cubic second derivative.
    Without noise its error is under 1% of the peak acceleration Aω²; with noise the RMS
    error stays within 1.5× that bias plus the filter's noise gain σ‖h‖/Δt² (h: its
    coefficients, from scipy's savgol_coeffs)."""
    rng = np.random.default_rng(0)
    dt, sigma, amp, om, window = 1 / 120, 5e-4, 0.5, 6.0, 15
    t = np.arange(0, 2, dt)
    clean = amp * np.sin(om * t)
    true = -amp * om**2 * np.sin(om * t)
    inner = slice(window, -window)

    def rms(a):
        return float(np.sqrt(np.mean((a - true)[inner] ** 2)))

    bias = rms(savgol(t, clean, window, 3, 2))
    assert bias < 0.01 * amp * om**2
    noisy = rms(savgol(t, clean + rng.normal(0, sigma, len(t)), window, 3, 2))
    noise = sigma * np.linalg.norm(savgol_coeffs(window, 3, deriv=2, delta=dt))
    assert noisy < 1.5 * (noise + bias)
    assert noisy > 0.5 * noise  # the noise really was there


def test_savitzky_golay_fits_the_true_times_of_uneven_mocap():
    """Mocap drops frames (a marker occluded) and jitters its stamps: a cubic sampled at
    120 Hz with ±1 ms jitter and frames 40–42 and 90 missing has its value and first two
    derivatives recovered exactly, edges included; on a uniform grid the filter is
    scipy's Savitzky–Golay."""
    rng = np.random.default_rng(1)
    t = np.arange(0, 1.2, 1 / 120) + rng.uniform(-1e-3, 1e-3, 144)
    t = np.delete(t, [40, 41, 42, 90])
    c = (0.3, -1.0, 4.0, 2.5)
    y = c[0] + c[1] * t + c[2] * t**2 + c[3] * t**3
    exact = [y, c[1] + 2 * c[2] * t + 3 * c[3] * t**2, 2 * c[2] + 6 * c[3] * t]
    for d in (0, 1, 2):
        np.testing.assert_allclose(savgol(t, y, 15, 3, d), exact[d], rtol=0, atol=1e-8)
    u = np.arange(0, 1.2, 1 / 120)
    ref = savgol_filter(np.sin(6 * u), 15, 3, deriv=2, delta=1 / 120, mode="interp")
    np.testing.assert_allclose(savgol(u, np.sin(6 * u), 15, 3, 2), ref, rtol=0, atol=1e-9)


def _csv(tmp_path, text):
    p = tmp_path / "f.csv"
    p.write_text(text)
    return p


def _rows(n=30):
    return "\n".join(f"{i / 120},{i * 0.05},0,0.1,0" for i in range(n))


@pytest.mark.parametrize(
    "text, message",
    [
        ("t,x,z,phi\n" + _rows(), "missing column 'theta'"),
        ("t,x,z,theta\n" + _rows(), "missing column 'phi'"),
        ("t,x,z,theta,phi\n" + _rows(5) + "\n0.01,0,0,0,0\n", "row 7, column 't'"),
        ("t,x,z,theta,phi\n" + _rows(3) + "\n0.5,nan,0,0,0\n", "row 5, column 'x'"),
        ("t,x,z,theta,phi\n" + _rows(3) + "\n0.5,1,,0,0\n", "row 5, column 'z'"),
        # degrees where radians go: a perch's 135° pitch, a 20° elevator
        ("t,x,z,theta,phi\n" + _rows(3) + "\n0.5,1,0,135,0\n", "row 5, column 'theta'"),
        ("t,x,z,theta,phi\n" + _rows(3) + "\n0.5,1,0,1,20\n", "row 5, column 'phi'"),
        ("t,x,z,theta,elevator_cmd\n" + _rows(3) + "\n0.5,1,0,1,-1.2\n", "elevator's range"),
    ],
)
def test_bad_csv_is_refused_naming_row_or_column(tmp_path, text, message):
    p = _csv(tmp_path, text)
    with pytest.raises(FlightDataError, match=message.replace("(", r"\(")):
        read_csv(p)
    res = CliRunner().invoke(app, ["validate", "flight", str(p)])
    assert res.exit_code == 2 and message in res.stderr and "Traceback" not in res.stderr


def test_the_same_flight_twice_is_refused(tmp_path):
    p = _csv(tmp_path, "t,x,z,theta,phi\n" + _rows())
    res = CliRunner().invoke(app, ["validate", "flight", str(p), str(tmp_path / "." / "f.csv")])
    assert res.exit_code == 2 and "given twice" in res.stderr and "Traceback" not in res.stderr


def test_csv_with_elevator_command_passes_through_the_servo(tmp_path):
    rows = "\n".join(f"{i / 120},{i * 0.05},0,0.1,{0.5 if i >= 10 else 0}" for i in range(40))
    traj = read_csv(_csv(tmp_path, "t,x,z,theta,elevator_cmd\n" + rows))
    assert traj.phi[10] == 0.0 and traj.phi[11] == pytest.approx(13.0 / 120)
    assert traj.phi[-1] == pytest.approx(0.5)


def test_the_replays_start_up_is_left_out_for_the_same_time_at_any_step(tmp_path):
    """The replayed wake starts from rest; its first 50 ms are dropped whatever `--dt` (a
    count of steps dropped 5 ms at 1 ms, and the impulsive start's lift deficit came in)."""
    from vpm_taichi.flightcheck import SKIP_S, replay
    from vpm_taichi.glider import GliderParams
    from vpm_taichi.model import VPMParams

    rows = "\n".join(f"{i / 120},{7 * i / 120},0,0.1,0" for i in range(60))
    traj = read_csv(_csv(tmp_path, "t,x,z,theta,phi\n" + rows))
    first = {}
    for dt in (0.01, 0.001):
        c = replay(traj, GliderParams(), VPMParams(), dt)
        first[dt] = c.t[0] - traj.t[7]  # the model starts half a window (7 frames) in
    assert first[0.01] == pytest.approx(SKIP_S, abs=1e-9)
    assert first[0.001] == pytest.approx(SKIP_S, abs=1e-9)


def test_sitl_flight_replay_vpm_is_unbiased_and_flat_plate_is_not(tmp_path):
    mission = tmp_path / "m.yaml"
    mission.write_text(
        "planner: {samples: 64, offline_iterations: 10}\npolicy: {samples: 32}\n"
        "controller: {replan_samples: 32, replan_fit_samples: 32, replan_iterations: 1}\n"
    )
    out = tmp_path / "fly"
    res = CliRunner().invoke(app, ["fly", "-m", str(mission), "--fast", "--out", str(out)])
    assert res.exit_code == 0, res.stderr
    js = tmp_path / "v.json"
    # Replayed at the SITL truth's own time step, the VPM is the truth.
    res = CliRunner().invoke(
        app,
        [
            "validate",
            "flight",
            str(out / "undisturbed-00.rrd"),
            "-m",
            str(mission),
            "--dt",
            "0.005",
            "--out",
            str(tmp_path / "v"),
            "--json",
            str(js),
        ],
    )
    assert res.exit_code == 0, res.stderr
    # Poses are stamped on arrival, the mocap latency after the glider was there: moved back
    # by it they lie on the truth's path (unshifted they led φ by 8 ms, ~1 m/s² at the
    # servo's rate limit).
    from rerun.chunk import RrdReader

    from vpm_taichi.flightcheck import read_recording

    t_true, x_true = [], []
    for c in RrdReader(out / "undisturbed-00.rrd").stream():
        b = c.to_record_batch()
        if c.entity_path == "/plots/state/x/truth" and "time" in b.schema.names:
            t_true += (b.column("time").cast("int64").to_numpy() * 1e-9).tolist()
            x_true += [v[0] for v in b.column("Scalars:scalars").to_pylist()]
    order = np.argsort(t_true)
    truth = {"t": np.asarray(t_true)[order], "x": np.asarray(x_true)[order]}
    off = {}
    for lag in (0.0, 0.008):
        tr = read_recording(out / "undisturbed-00.rrd", lag)
        inside = (tr.t > truth["t"][0]) & (tr.t < truth["t"][-1])
        off[lag] = np.abs(tr.x - np.interp(tr.t, truth["t"], truth["x"]))[inside].mean()
    assert off[0.008] < 0.25 * off[0.0]
    pooled = json.loads(js.read_text())["pooled"]
    assert abs(pooled["VPM"]["mean"]) < 0.5
    assert abs(pooled["flat plate"]["mean"]) > 2.0
    assert pooled["VPM"]["std"] < pooled["flat plate"]["std"]
