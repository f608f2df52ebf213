"""`vpm simulate` end to end: exit codes, the .rrd it writes, and user errors."""

import io
import json
import zipfile

import numpy as np
import pytest
from rerun.chunk import RrdReader
from typer.testing import CliRunner

from cli import app
from vpm_taichi import commands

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


WAKE_AND_WING = (
    ("/world/wake", "Points3D:positions"),
    ("/world/glider/wing", "LineStrips3D:strips"),
)


def _by_time(path, entity, component) -> dict:
    """{time [ms, rounded]: value} of `component` on `entity`."""
    out = {}
    for chunk in RrdReader(path).stream():
        b = chunk.to_record_batch()
        if chunk.entity_path == entity and "time" in b.schema.names and component in b.schema.names:
            ms = [round(t / 1e6) for t in b.column("time").cast("int64").to_pylist()]
            out.update(zip(ms, b.column(component).to_pylist(), strict=True))
    return out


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
    # each snapshot is the wake after its step, beside the wing at the step's end: the
    # newest vortex, shed 0.25 of a step's travel (7 cm) behind the TE at the step's start,
    # is then 1.25 travels behind it (shown at the step's start it read 0.25: the whole
    # wake and the ring a step ahead of the plate)
    wake_at, wing_at = (_by_time(out, e, c) for e, c in WAKE_AND_WING)
    assert min(wake_at) == 10 and max(wake_at) == 600  # ms: the steps' ends
    for k in (5, 30):
        te0, te1 = (np.array(wing_at[10 * i][0][-1]) for i in (k, k + 1))  # the TE, step ends
        gap = np.linalg.norm(te1 - np.array(wake_at[10 * (k + 1)][-1]))
        assert gap == pytest.approx(1.25 * np.linalg.norm(te1 - te0), abs=0.01)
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


def test_an_abort_in_a_command_is_one_line(monkeypatch):
    """typer turns EOF (at a prompt, a closed stdin) into its Abort; the handler named an
    Abort that typer 0.29's click copy does not have, so any exception click did not
    handle became an AttributeError traceback."""

    def aborting(*args, **kwargs):
        raise EOFError

    monkeypatch.setattr(commands, "validate_theory", aborting)
    res = runner.invoke(app, ["validate", "theory"])
    assert res.exit_code == 1 and res.stderr.strip() == "error: aborted"

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(commands, "validate_theory", interrupted)
    res = runner.invoke(app, ["validate", "theory"])  # typer's own exit 130 says nothing
    assert res.exit_code == 130 and res.stderr.strip() == "error: interrupted (Ctrl-C)"


def test_an_unexpected_exception_keeps_its_own_traceback(monkeypatch):
    def failing(*args, **kwargs):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(commands, "validate_theory", failing)
    res = runner.invoke(app, ["validate", "theory"])
    assert isinstance(res.exception, ZeroDivisionError)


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
    # a member whose header declares 745 GiB (np.load allocates it before reading)
    with zipfile.ZipFile(good) as z:
        members = {n: z.read(n) for n in z.namelist()}
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f8", "fortran_order": False, "shape": (10**11,)}
    )
    members["gains.npy"] = header.getvalue() + bytes(64)
    huge = tmp_path / "huge.npz"
    with zipfile.ZipFile(huge, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    res = runner.invoke(app, ["simulate", "--plan", str(huge), "--out", str(tmp_path / "x.rrd")])
    assert "not a readable plan file (an array's header declares" in _one_line_error(res)
    text = tmp_path / "notes.txt"
    text.write_text("not a plan\n")
    res = runner.invoke(app, ["fly", "--fast", "--plan", str(text), "--out", str(tmp_path / "o")])
    assert "not a plan file (not an .npz" in _one_line_error(res)


@pytest.mark.parametrize(
    "defect, message",
    [
        ({"gains": np.zeros(3)}, "its gains has shape (3,), not (3, 7)"),
        ({"x_nominal": np.zeros((4, 3))}, "its x_nominal has shape (4, 3), not (4, 7)"),
        ({"x_nominal": np.full((4, 7), "a")}, "its x_nominal is not real numbers (<U1)"),
        ({"gains": np.zeros((3, 7), complex)}, "its gains is not real numbers (complex128)"),
        ({"dt": 1e-300}, "time step 1e-300 is not a plan's"),
        ({"delay_steps": 3}, "its delay of 3 steps does not fit its 3 steps"),
        ({"u_nominal": np.zeros(0)}, "its u_nominal has shape (0,): no steps to fly"),
        ({"meta": "[1, 2]"}, "not a readable plan file"),
        ({"meta": '{"dt": 0.01, "delay_steps": null}'}, "not a readable plan file"),
    ],
)
def test_a_plan_file_unfit_to_fly_is_refused_before_launch(tmp_path, defect, message):
    """Each used to pass the load and fail later; a gain of the wrong shape did so after the
    launch, in the control loop, and lost the flight's log."""
    import json

    from vpm_taichi.perching import Plan

    parts = {"dt": 0.01, "x_nominal": np.zeros((4, 7)), "gains": np.zeros((3, 7))}
    parts |= {k: v for k, v in defect.items() if k in ("dt", "x_nominal", "gains")}
    u = defect.get("u_nominal", np.zeros(3))
    plan = Plan(parts["dt"], parts["x_nominal"], u, parts["gains"], np.zeros(3), [1.0], {}, {})
    plan.delay_steps = defect.get("delay_steps", 0)
    path = tmp_path / "p.npz"
    plan.save(path)
    if "meta" in defect:  # the JSON metadata rewritten
        with np.load(path) as f:
            arrays = {k: f[k] for k in f.files}
        np.savez(path, **(arrays | {"meta": np.array(defect["meta"])}))
        json.loads(defect["meta"])  # valid JSON, just not a plan's
    res = runner.invoke(app, ["simulate", "--plan", str(path), "--out", str(tmp_path / "x.rrd")])
    assert message in _one_line_error(res)
    assert not (tmp_path / "x.rrd").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["simulate", "--speed", "3"], "--speed does not apply to --motion glider"),
        (
            ["simulate", "--motion", "impulsive", "--pitch-rate-deg", "100"],
            "--pitch-rate-deg does not apply to --motion impulsive",
        ),
        (["simulate", "--motion", "impulsive", "--alpha-deg", "1e308"], "must be in [-90, 90]"),
        (["plan", "--figure", "f.png"], "--figure is the sweep's: give --sweep"),
        (["plan", "--sweep-points", "3"], "--sweep-points is the sweep's: give --sweep"),
        (["plan", "--out", "same.npz", "--log", "same.npz"], "--out and --log name the same path"),
        (["plan", "--ring-bound", "--out", "rb.npz"], "--out does not apply"),
        (["plan", "--ring-bound", "--sweep"], "--sweep does not apply"),
        (["fly", "--characterize", "--threads", "2"], "--threads does not apply to it"),
        (["plan", "--sweep-range", "0,1e6"], "within [0, 30] m/s"),  # a sweep of NaN costs
        (["fly", "--characterize", "--out", "o"], "--out does not apply to it"),
        (["fly", "--characterize", "--trials", "2"], "--trials 2: a characterization fires at"),
    ],
)
def test_an_option_that_would_be_ignored_is_refused(tmp_path, monkeypatch, args, message):
    """Each ran to the end doing something else than asked (no figure, the same speed)."""
    monkeypatch.chdir(tmp_path)
    assert message in _one_line_error(runner.invoke(app, args))
    assert not list(tmp_path.iterdir())  # nothing written


def test_an_output_folder_under_a_file_is_refused_before_validating(tmp_path):
    (tmp_path / "afile").write_text("")
    res = runner.invoke(app, ["validate", "theory", "--out", str(tmp_path / "afile" / "sub")])
    assert "afile is a file, not a folder" in _one_line_error(res)
    res = runner.invoke(app, ["validate", "flight", "x.rrd", "--out", str(tmp_path / "afile")])
    assert "is a file; give a folder" in _one_line_error(res)


def test_a_gpu_arch_that_does_not_start_is_refused(capfd):
    """Taichi falls back to the CPU with a warning: a bench labelled cuda ran on the CPU. Its
    own warnings (written by its C++ logger, under our one line) are kept quiet."""
    import taichi as ti

    from vpm_taichi import runtime

    try:
        runtime.init("cuda", "f64")
    except runtime.ArchUnavailable as err:
        assert str(err) == "--arch cuda: Taichi cannot start it on this machine"
        assert "[W " not in capfd.readouterr().err
    else:
        assert ti.lang.impl.current_cfg().arch == ti.cuda  # a machine with a GPU
    runtime.init("cpu", "f64")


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


def test_a_mission_path_with_a_folder_is_never_swapped_for_a_shipped_one(tmp_path):
    """`typo/perch_disturbed.yaml` must fail, not fly the shipped mission of that name; a
    bare name (with or without .yaml) is the shipped one."""
    res = runner.invoke(app, ["simulate", "-m", "typo/perch_disturbed.yaml", "--steps", "3"])
    assert "typo/perch_disturbed.yaml" in _one_line_error(res) and "cannot read" in res.stderr
    from vpm_taichi.missions import load_mission

    assert load_mission("perch") == load_mission("perch.yaml")


def test_outputs_under_a_file_are_refused_before_any_work(tmp_path):
    f = tmp_path / "a.yaml"
    f.write_text("name: x\n")
    for args in (
        ["simulate", "--steps", "3", "--json", str(f / "r.json")],
        ["plan", "--out", str(f / "p.npz")],
        ["plan", "--figure", str(tmp_path / "sweep.txt"), "--sweep"],
        ["fly", "--fast", "--out", str(f / "sub")],
        ["validate", "flight", str(f), "--json", str(f / "v.json")],
    ):
        res = runner.invoke(app, args)
        msg = _one_line_error(res)
        assert "planning" not in res.stderr and ("is a file" in msg or ".png" in msg), args


def test_fly_refuses_a_plan_of_another_step_or_horizon_and_a_box_without_the_launch(tmp_path):
    from vpm_taichi.perching import Plan

    plan = Plan(
        0.005, np.zeros((78, 7)), np.zeros(77), np.zeros((77, 7)), np.zeros(77), [1.0], {}, {}
    )
    p = tmp_path / "p.npz"
    plan.save(p)
    res = runner.invoke(app, ["fly", "--fast", "--plan", str(p), "--out", str(tmp_path / "o")])
    assert "made with dt = 0.005 s over 77 steps" in _one_line_error(res)
    # a plan without its fitted A, B (an older file): the delay predictor cannot use it
    old = Plan(0.01, np.zeros((78, 7)), np.zeros(77), np.zeros((77, 7)), np.zeros(77), [1.0], {})
    old.save(p)
    res = runner.invoke(app, ["fly", "--fast", "--plan", str(p), "--out", str(tmp_path / "o")])
    assert "has no fitted model (A, B)" in _one_line_error(res)
    box = tmp_path / "box.yaml"
    box.write_text("controller: {safety_box: [100, 101, 100, 101]}\n")
    res = runner.invoke(app, ["fly", "--fast", "-m", str(box), "--out", str(tmp_path / "b")])
    assert "does not hold the launch point" in _one_line_error(res)


def test_fly_does_not_overwrite_an_earlier_runs_logs(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "undisturbed-00.rrd").write_bytes(b"earlier")
    res = runner.invoke(app, ["fly", "--fast", "--out", str(out)])
    assert "holds earlier flight logs (undisturbed-00.rrd)" in _one_line_error(res)
    assert (out / "undisturbed-00.rrd").read_bytes() == b"earlier"


def test_non_finite_values_never_reach_json(tmp_path):
    from cli import write_json

    js = tmp_path / "r.json"
    write_json(js, {"median_m": float("nan"), "ci": [1.0, float("inf")], "n": 3})
    assert json.loads(js.read_text()) == {"median_m": None, "ci": [1.0, None], "n": 3}


def test_simulate_refuses_non_finite_angles_and_plan_names_the_file_it_writes(tmp_path):
    res = runner.invoke(app, ["simulate", "--motion", "impulsive", "--alpha-deg", "nan"])
    assert "--alpha-deg nan: not a finite number" in _one_line_error(res)
    res = runner.invoke(app, ["bench", "--threads", "65536"])
    assert res.exit_code == 2 and "--threads" in res.stderr


def test_a_prescribed_motions_final_state_is_after_its_last_step(tmp_path):
    """10 steps of 10 ms at 7 m/s end at x = 0.70 m (it reported the last sample, 0.63)."""
    import json

    js = tmp_path / "r.json"
    res = runner.invoke(
        app,
        ["simulate", "--motion", "impulsive", "--steps", "10", "--speed", "7", "--dt", "0.01"]
        + ["--out", str(tmp_path / "r.rrd"), "--json", str(js)],
    )
    assert res.exit_code == 0, res.stderr
    assert json.loads(js.read_text())["final_state"][0] == pytest.approx(0.70)


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["simulate", "--out", "{d}/same.rrd", "--json", "{d}/same.rrd"], "--json and --out name"),
        (["plan", "--out", "{d}/p.npz", "--json", "{d}/p.npz"], "--json and --out name"),
        (["plan", "--log", "{d}/p.rrd", "--json", "{d}/p.rrd"], "--json and --log name"),
        (["simulate", "-m", "{d}/mine.yaml", "--json", "{d}/mine.yaml"], "is the mission"),
        (["plan", "-m", "{d}/mine.yaml", "--log", "{d}/mine.yaml"], "is the mission"),
        (["validate", "flight", "{d}/f.csv", "--json", "{d}/f.csv"], "is the flight log"),
        (
            ["fly", "--fast", "--out", "{d}/o", "--json", "{d}/o/undisturbed-00.rrd"],
            "inside --out",
        ),
    ],
)
def test_outputs_that_would_overwrite_each_other_or_an_input_are_refused(tmp_path, args, expected):
    """Each of these exited 0 having replaced a log, a plan, the mission or the user's CSV
    with a JSON summary (or a log): now one line before any work, nothing touched."""
    (tmp_path / "mine.yaml").write_text("planner: {samples: 16}\n")
    (tmp_path / "f.csv").write_text("t,x,z,theta,phi\n0,0,0,0,0\n")
    before = {p: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    res = runner.invoke(app, [a.format(d=tmp_path) for a in args])
    assert expected in _one_line_error(res), res.stderr
    assert {p: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before


@pytest.mark.parametrize(
    "args",
    [
        ["simulate", "--steps", "2", "--out", "/proc/vpm-x.rrd"],
        ["simulate", "--steps", "2", "--out", "/dev/full"],
        ["fly", "--fast", "--out", "/proc/vpm-flyout"],
        ["tune", "--seeds", "2", "--holdout", "0", "--out", "/proc/vpm-tune"],
        ["validate", "theory", "--out", "/proc/vpm-vt"],
        ["plan", "--iterations", "1", "--json", "/proc/vpm-p.json"],
    ],
)
def test_an_output_that_takes_no_file_is_refused_before_the_work(args):
    """/proc takes no file even for root (permissions say nothing there): refused at once,
    not after the flights or the search (a tune lost every result at its end)."""
    msg = _one_line_error(runner.invoke(app, args), code=2 if "/dev/full" in args else 1)
    assert "/proc/" in msg or "/dev/full" in msg
    assert "cannot write" in msg or "not a regular file" in msg


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["fly", "--trials", "-1"], "error: Invalid value for '--trials'"),
        (["fly", "--condition", "foo"], "error: Invalid value for '--condition'"),
        (["simulate", "--steps", "abc"], "error: Invalid value for '--steps'"),
        (["tune", "--workers", "0"], "error: Invalid value for '--workers'"),
        (["nosuch"], "error: No such command 'nosuch'"),
        (["plan", "--bogus"], "error: No such option: --bogus"),
    ],
)
def test_option_errors_are_one_line_like_every_other_error(args, expected):
    """Click printed usage, a hint, a blank line and then the error: four lines."""
    msg = _one_line_error(runner.invoke(app, args))
    assert msg.startswith(expected) and msg.endswith("--help)"), msg


def test_vpm_alone_still_prints_the_help():
    res = runner.invoke(app, [])
    assert "Usage: " in res.output and "Commands:" in res.output and "simulate" in res.output
