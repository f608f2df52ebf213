"""`vpm`: the command line of the perching glider's vortex-particle planner and controller."""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import sys
import time
from datetime import datetime
from enum import Enum
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

app = typer.Typer(
    help="CFD-in-the-loop perching: a batched vortex particle model of a glider.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help texts carry units such as [s] and [m/s], not markup
)

LOG_DIR = Path("logs")
os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")  # keep stdout for results


class Motion(str, Enum):
    glider = "glider"
    impulsive = "impulsive"
    pitch_ramp = "pitch-ramp"


class ArchChoice(str, Enum):
    cpu = "cpu"
    cuda = "cuda"
    vulkan = "vulkan"
    auto = "auto"


class PrecisionChoice(str, Enum):
    f32 = "f32"
    f64 = "f64"


def fail(message: str, code: int = 2) -> None:
    """A user's error: one line on stderr and a non-zero exit, no traceback."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def _load(mission_path: str, overrides: dict[str, Any]):
    """The mission with command-line overrides; an error names the option it came from
    (`--steps 0` is about --steps, whatever else was given)."""
    from vpm_taichi.missions import MissionError, load_mission, parse_mission

    try:
        mission = load_mission(mission_path)
    except MissionError as err:
        fail(str(err))
    if not overrides:
        return mission
    data = mission.model_dump()
    for dotted, value in overrides.items():
        section, key = dotted.split(".")
        data[section][key] = value
    try:
        return parse_mission(data, f"mission {mission_path}")
    except MissionError as err:
        named = [d for d in overrides if err.key == d or str(err).find(f" {d} ") >= 0]
        if named:
            option = "--" + named[0].split(".")[1].replace("_", "-")
            fail(f"option {option} {overrides[named[0]]}: {str(err).split(': ', 1)[1]}")
        fail(f"{err} (with {', '.join(f'{k} = {v}' for k, v in overrides.items())})")


def _exit_code(err: BaseException) -> int:
    """130 for Ctrl-C (the shell's convention for SIGINT), 1 for any other interruption."""
    return 130 if isinstance(err, KeyboardInterrupt) else 1


def _rerun_command(path: Path) -> str:
    """The command that opens `path`: the viewer beside this Python when it is there (a venv
    that was not activated), else plain `rerun`."""
    exe = Path(sys.executable).parent / "rerun"
    return f"{exe if exe.exists() else 'rerun'} {path}"


def _writable_file(option: str, path: Path) -> None:
    """A log path that is a folder or cannot be created is a one-line error before any work."""
    if path.is_dir():
        fail(f"{option} {path}: is a folder; give a file name (e.g. {path / 'run.rrd'})")


def _load_plan(path: Path):
    """A `vpm plan` file, or a one-line error (truncated, not a plan, not finite)."""
    import zipfile

    from vpm_taichi.perching import Plan

    try:
        plan = Plan.load(path)
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as err:
        fail(f"--plan {path}: not a readable plan file ({str(err)[:80] or type(err).__name__})")
    if not all(np.isfinite(a).all() for a in (plan.x_nominal, plan.u_nominal, plan.gains)):
        fail(f"--plan {path}: its nominal or gains are not finite")
    if not (isinstance(plan.dt, (int, float)) and 0 < plan.dt <= 0.1):
        fail(f"--plan {path}: time step {plan.dt!r} is not a plan's")
    return plan


def write_json(path: Path, payload: object) -> None:
    """Write a --json result; a path that cannot be written is a one-line error."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(payload, indent=2))
    except OSError as err:
        fail(f"--json {path}: cannot write ({err.strerror or err})", 1)


_RUNS = itertools.count()


def _run_stamp() -> str:
    """A name unique to this run: the time, the process id, and a counter within the process
    (two runs started in the same second, in one process or two, never share a log)."""
    n = next(_RUNS)
    return f"{datetime.now().strftime('%Y%m%d-%H%M%S')}-{os.getpid()}" + (f"-{n}" if n else "")


def _default_log(kind: str) -> Path:
    return LOG_DIR / f"{kind}-{_run_stamp()}.rrd"


@app.callback()
def main() -> None:
    """CFD-in-the-loop perching: a batched vortex particle model of a glider."""


@app.command()
def simulate(
    mission: Annotated[str, typer.Option("--mission", "-m", help="Mission YAML.")] = "perch.yaml",
    motion: Annotated[
        Motion, typer.Option(help="Free glider flight or a prescribed plate motion.")
    ] = Motion.glider,
    steps: Annotated[int | None, typer.Option(help="Steps (default: the mission's).")] = None,
    dt: Annotated[
        float | None, typer.Option(help="Time step [s] (default: the mission's).")
    ] = None,
    speed: Annotated[
        float | None, typer.Option(help="Prescribed speed [m/s] (default: initial ẋ).")
    ] = None,
    alpha_deg: Annotated[float, typer.Option(help="Impulsive start: angle of attack.")] = 5.0,
    pitch_rate_deg: Annotated[float, typer.Option(help="Pitch ramp rate [deg/s].")] = 200.0,
    pitch_max_deg: Annotated[float, typer.Option(help="Pitch ramp final pitch [deg].")] = 60.0,
    disturbance: Annotated[
        bool | None,
        typer.Option("--disturbance/--no-disturbance", help="Fire the mission's vortex ring."),
    ] = None,
    plan_file: Annotated[
        Path | None,
        typer.Option("--plan", help="Fly a `vpm plan` file: its nominal and TVLQR policy."),
    ] = None,
    out: Annotated[Path | None, typer.Option(help="Rerun log (.rrd).")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="Write a summary.")] = None,
    arch: Annotated[ArchChoice, typer.Option(help="Taichi backend.")] = ArchChoice.cpu,
    precision: Annotated[
        PrecisionChoice | None, typer.Option(help="Float precision (default: the mission's).")
    ] = None,
) -> None:
    """Fly the glider open loop (or move the plate), log wake and loads to Rerun."""
    overrides = {
        k: v
        for k, v in {
            "simulation.steps": steps,
            "simulation.dt": dt,
            "simulation.precision": precision.value if precision else None,
        }.items()
        if v is not None
    }
    flown = None
    if out is not None:
        _writable_file("--out", out)
    if plan_file is not None:
        flown = _load_plan(plan_file)
        if motion is not Motion.glider:
            fail("--plan flies the glider: it cannot be combined with a prescribed --motion")
        if dt is not None and abs(dt - flown.dt) > 1e-12:
            fail(f"--dt {dt}: the plan was made with dt = {flown.dt} and its gains need it")
        overrides["simulation.dt"] = flown.dt
        overrides["simulation.steps"] = steps or len(flown.u_nominal)
    m = _load(mission, overrides)
    if disturbance and m.disturbance is None:
        fail(f"--disturbance: mission {mission} has no disturbance section")
    ring = m.disturbance if disturbance is not False else None
    sim_cfg = m.simulation
    if speed is not None and not (0 < speed <= 100):
        fail(f"--speed: must be in (0, 100] m/s, got {speed}")

    from vpm_taichi import runtime

    runtime.init(arch.value, sim_cfg.precision)
    from vpm_taichi import recording, scenarios
    from vpm_taichi.glider import XDOT, ZDOT

    sim = scenarios.simulator_for(m)
    x0 = np.asarray(sim_cfg.initial_state, float)
    u = kin = None
    n = sim_cfg.steps
    v = speed if speed is not None else float(np.hypot(x0[XDOT], x0[ZDOT]))
    law = None
    if flown is not None:
        if n > len(flown.u_nominal):
            fail(f"--steps {n}: the plan covers {len(flown.u_nominal)} steps")
        law = flown.feedback_law()
        u = np.zeros(n)
    elif motion is Motion.glider:
        u = scenarios.elevator_rates(sim_cfg.elevator_rate_schedule, n, sim_cfg.dt)
    elif v <= 0:
        fail("prescribed motion needs a speed > 0 (--speed)")
    elif motion is Motion.impulsive:
        kin = scenarios.impulsive_start(v, math.radians(alpha_deg), n, sim_cfg.dt)
    else:
        kin = scenarios.pitch_ramp(
            v, math.radians(pitch_rate_deg), math.radians(pitch_max_deg), n, sim_cfg.dt
        )

    log_path = out or _default_log("simulate")
    try:
        rec = recording.open_recording(log_path)
    except OSError as err:
        fail(f"--out {log_path}: cannot write ({err.strerror or err})", 1)
    t0 = time.perf_counter()
    with typer.progressbar(length=n, label="simulating", file=sys.stderr) as bar:
        done = [0]

        def progress(k: int) -> None:
            bar.update(k - done[0])
            done[0] = k

        result = scenarios.run(
            sim,
            x0,
            elevator_rate=u,
            kinematics=kin,
            feedback=law,
            disturbance=ring,
            progress=progress,
        )
    wall = time.perf_counter() - t0
    recording.log_run(rec, result, sim.glider_params, sim.layout)
    recording.close_recording(rec)

    r = result.result
    final = r.traj[0, -1]
    if flown is not None:
        from vpm_taichi.perching import position_error

        tgt = np.asarray(m.planner.target_state)
        typer.echo(
            f"flew {plan_file} closed loop: final distance to x_d "
            f"{100 * position_error(r.traj[0], tgt):.1f} cm (plan's nominal: "
            f"{100 * position_error(flown.x_nominal, tgt):.1f} cm)"
        )
    summary = {
        "mission": str(mission),
        "motion": motion.value,
        "steps": n,
        "dt": sim_cfg.dt,
        "precision": sim_cfg.precision,
        "final_state": final.tolist(),
        "max_abs_wing_force_N": float(np.abs(r.force[0]).max()),
        "lev_shedding_fraction": float(r.shed.mean()),
        "final_wake_particles": int(result.result.wake.count[0, -1]),
        "max_abs_total_circulation": float(np.abs(r.total_circulation).max()),
        "disturbance_gamma": result.disturbance_gamma,
        "disturbance_inject_step": result.inject_step,
        "wall_time_s": wall,
        "log": str(log_path),
    }
    if not np.isfinite(r.traj).all():
        typer.echo("warning: the state diverged (non-finite values); see the log", err=True)
    typer.echo(
        f"{motion.value}: {n} steps of {sim_cfg.dt:g} s in {wall:.2f} s; final x_g = "
        + np.array2string(final, precision=3, separator=", ")
    )
    typer.echo(f"log: {log_path}\nopen it with: {_rerun_command(log_path)}")
    if json_path is not None:
        write_json(json_path, summary)


@app.command()
def bench(
    mission: Annotated[str, typer.Option("--mission", "-m", help="Mission YAML.")] = "perch.yaml",
    arch: Annotated[ArchChoice, typer.Option(help="Taichi backend.")] = ArchChoice.cpu,
    threads: Annotated[
        int | None, typer.Option(min=1, help="CPU threads (default: all cores).")
    ] = None,
    steps: Annotated[int, typer.Option(min=1, max=10000, help="Steps per rollout.")] = 80,
    repeats: Annotated[int, typer.Option(min=1, max=100, help="Timed runs per row.")] = 7,
    batches: Annotated[
        str, typer.Option(help="Comma-separated batch sizes (default: the paper's table).")
    ] = "1,128,256,512,1024",
    json_path: Annotated[Path | None, typer.Option("--json", help="Write the results.")] = None,
) -> None:
    """Time batched f32 rollouts against the paper's table and the NumPy reference."""
    from dataclasses import asdict

    try:
        sizes = [int(b) for b in batches.split(",")]
    except ValueError:
        fail(f"--batches: expected comma-separated integers, got {batches!r}")
    if not sizes or min(sizes) < 1 or max(sizes) > 65536:
        fail(f"--batches: sizes must be in [1, 65536], got {batches!r}")
    m = _load(mission, {"model.max_wake_particles": 60, "simulation.precision": "f32"})
    from vpm_taichi import runtime

    runtime.init(arch.value, "f32", threads, offline_cache=False)  # measure a real JIT compile
    from vpm_taichi import bench as B
    from vpm_taichi import scenarios

    sim = scenarios.simulator_for(m)
    x0 = np.asarray(m.simulation.initial_state, float)
    base = scenarios.elevator_rates(m.simulation.elevator_rate_schedule, steps, sim.dt)
    t0 = time.perf_counter()
    sim.rollout(sim.initial_state(x0), base[:1])
    first_call = time.perf_counter() - t0
    vpm = sim.vpm
    settings = {
        "steps": steps,
        "dt": sim.dt,
        "bound_vortices": vpm.bound_vortices,
        "max_wake": vpm.max_wake,
        "alpha_crit_deg": round(math.degrees(vpm.alpha_crit), 6),
        "core_radius_chords": vpm.core_radius_chords,
        "decay_rate": vpm.decay_rate,
        "merge_rule": vpm.merge_rule,
        "disturbance_pairs": vpm.max_disturbance_pairs,
    }
    result = B.BenchResult(
        machine=B.machine_description(),
        arch=arch.value,
        threads=threads,
        precision="f32",
        settings=settings,
        first_call_s=first_call,
    )
    typer.echo(f"machine: {result.machine}; taichi arch {arch.value}, threads {threads or 'all'}")
    typer.echo("model: " + ", ".join(f"{k}={v}" for k, v in settings.items()))
    typer.echo(f"first call (JIT compile, no offline cache): {first_call:.2f} s")
    typer.echo(
        f"{'B':>5} {'ms (median)':>12} {'ms (min)':>9} {'paper ms':>9} {'steps/s':>10}"
        f" {'pairs/s':>9} {'numpy ms':>9} {'speed-up':>8}"
    )

    def show(r: B.BenchRow) -> None:
        paper = f"{r.paper_ms:.1f}" if r.paper_ms is not None else "-"
        npy = f"{r.numpy_ms:.0f}" if r.numpy_ms is not None else "-"
        sp = f"{r.speedup:.0f}x" if r.speedup is not None else "-"
        typer.echo(
            f"{r.batch:>5} {r.ms_median:>12.2f} {r.ms_min:>9.2f} {paper:>9} "
            f"{r.model_steps_per_s:>10.3g} {r.pairs_per_s:>9.3g} {npy:>9} {sp:>8}"
        )

    result.rows = B.run(sim, x0, base, sizes, repeats, progress=show)
    result.pair_ceiling_per_s = B.pair_ceiling()
    floor = {r.batch: r.pairs_per_s * r.ms_median / result.pair_ceiling_per_s for r in result.rows}
    typer.echo(
        f"pair-loop ceiling (bare regularized gather, B=256, 64 sources): "
        f"{result.pair_ceiling_per_s:.3g} pairs/s; at that rate the live pairs alone take "
        + ", ".join(f"B={b}: {ms:.1f} ms" for b, ms in floor.items())
    )
    from vpm_taichi import perching

    planner = perching.PerchPlanner(sim, m.perch_settings())
    n = m.planner.horizon_steps
    mean = scenarios.elevator_rates(m.simulation.elevator_rate_schedule, n, sim.dt)
    result.replan = B.replan_cycle(planner, sim.initial_state(x0), mean)
    rp, k = result.replan, m.planner.samples
    cycle = m.planner.iterations * rp.mppi_iteration_s + rp.fit_rollouts_s + rp.fit_and_riccati_s
    typer.echo(
        f"replan cycle: one MPPI iteration ({k} x {n} steps) {1e3 * rp.mppi_iteration_s:.1f} ms;"
        f" policy: {m.policy.samples} fit rollouts {1e3 * rp.fit_rollouts_s:.1f} ms, "
        f"least-squares fit + Riccati {1e3 * rp.fit_and_riccati_s:.1f} ms (paper: 9 ms); "
        f"{m.planner.iterations} iterations + policy = "
        f"{1e3 * cycle:.0f} ms per replan (budget 100 ms at 10 Hz)"
    )
    if json_path is not None:
        payload = asdict(result)
        for row, r in zip(payload["rows"], result.rows, strict=True):
            row["speedup"] = r.speedup
        write_json(json_path, payload)


@app.command()
def plan(
    mission: Annotated[str, typer.Option("--mission", "-m", help="Mission YAML.")] = "perch.yaml",
    iterations: Annotated[
        int | None,
        typer.Option(min=1, max=10000, help="MPPI iterations (default: the mission's offline)."),
    ] = None,
    out: Annotated[Path | None, typer.Option(help="Plan file (.npz).")] = None,
    log: Annotated[Path | None, typer.Option(help="Rerun log (.rrd).")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="Write a summary.")] = None,
    sweep: Annotated[bool, typer.Option(help="Initial-ẋ sweep of the plan's policies.")] = False,
    sweep_points: Annotated[int, typer.Option(min=2, max=1001)] = 21,
    figure: Annotated[Path | None, typer.Option(help="Sweep figure (.png).")] = None,
    arch: Annotated[ArchChoice, typer.Option(help="Taichi backend.")] = ArchChoice.cpu,
    threads: Annotated[int | None, typer.Option(min=1, help="CPU threads.")] = None,
) -> None:
    """Plan the perch (MPPI over VPM rollouts) and its least-squares TVLQR policy."""
    m = _load(mission, {})
    for option, path in (("--out", out), ("--log", log), ("--figure", figure)):
        if path is not None:
            _writable_file(option, path)
    from vpm_taichi import runtime

    runtime.init(arch.value, "f32", threads)
    from vpm_taichi import perching, recording, scenarios

    sim = scenarios.simulator_for(m)
    planner = perching.PerchPlanner(sim, m.perch_settings())
    x0 = np.asarray(m.simulation.initial_state, float)
    base = sim.initial_state(x0)
    ring = perching.ring_from(m.disturbance, sim.dt)
    n = m.planner.horizon_steps
    mean0 = scenarios.elevator_rates(m.simulation.elevator_rate_schedule, n, sim.dt)
    its = iterations or m.planner.offline_iterations
    result = planner.plan(base, mean0, ring, iterations=its)
    last = result.mppi.iterations[-1]
    sample_traj = planner.rollouts(base, last.samples, ring).traj
    stamp = _run_stamp()
    out = out or LOG_DIR / f"plan-{stamp}.npz"
    log = log or LOG_DIR / f"plan-{stamp}.rrd"
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        result.save(out)
        rec = recording.open_recording(log)
    except OSError as err:
        fail(f"cannot write {err.filename}: {err.strerror}", 1)
    recording.log_plan(rec, result, sample_traj, last.costs, sim.glider_params, sim.layout)

    t = result.timings
    err = result.final_error(planner.target)
    hist = result.cost_history
    k = planner.settings.mppi.samples
    typer.echo(
        f"MPPI: {its} iterations x {k} samples x {n} steps in {t['mppi_s']:.2f} s "
        f"({1e3 * t['mppi_s'] / its:.0f} ms per iteration)"
    )
    typer.echo(
        "terminal cost J per iteration: "
        + " ".join(f"{c:.3g}" for c in hist[:: max(1, len(hist) // 12)])
        + f" ... {hist[-1]:.3g}"
    )
    xf = np.array(err["final_state"])
    typer.echo(
        "nominal final state [x, z, θ, φ, ẋ, ż, θ̇] = "
        + np.array2string(xf, precision=3, separator=", ")
        + f"; position error {100 * err['position_m']:.1f} cm, pitch error "
        f"{math.degrees(err['pitch_rad']):+.1f}° (x_d = "
        + np.array2string(planner.target, precision=3, separator=", ")
        + ")"
    )
    typer.echo(
        f"policy: {planner.settings.policy.samples} rollouts {1e3 * t['fit_rollouts_s']:.1f} ms, "
        f"least-squares fit {1e3 * t['fit_s']:.1f} ms, Riccati {1e3 * t['riccati_s']:.1f} ms; "
        f"fit residual (RMS acceleration) median {np.median(result.fit_residual):.3g}"
    )
    summary = {
        "mission": mission,
        "iterations": its,
        "cost_history": hist,
        "final_error": err,
        "timings_s": t,
        "plan": str(out),
        "log": str(log),
    }
    if sweep:
        fd = planner.fd_model(base, result.x_nominal, result.u_nominal, ring)
        fd_gains = planner.gains(fd)
        x_dot = np.linspace(6.0, 8.0, sweep_points)
        sw = perching.sweep_initial_speed(planner, base, result, fd_gains, x_dot, ring)
        recording.log_sweep(rec, sw)
        fig = figure or LOG_DIR / f"sweep-{stamp}.png"
        from vpm_taichi import figures

        figures.sweep_figure(sw, fig)
        typer.echo(f"sweep of initial ẋ over [6, 8] m/s ({sweep_points} points), closed loop:")

        def span(roa) -> str:
            return f"[{roa[0]:.2f}, {roa[1]:.2f}] m/s" if roa else "none"

        for name in sw.cost:
            typer.echo(
                f"  {name:>9}: median cost {np.median(sw.cost[name]):.3g}; region of attraction"
                f" for < 5 cm to x_d {span(sw.roa(name))}, to the nominal's end "
                f"{span(sw.roa(name, tracking=True))}"
            )
        typer.echo(f"figure: {fig}")
        summary["sweep"] = sw.summary()
        summary["figure"] = str(fig)
    recording.close_recording(rec)
    typer.echo(f"plan: {out}\nlog: {log}\nopen it with: {_rerun_command(log)}")
    if json_path is not None:
        write_json(json_path, summary)


class ConditionChoice(str, Enum):
    mission = "mission"
    undisturbed = "undisturbed"
    uncompensated = "uncompensated"
    compensated = "compensated"
    oracle = "oracle"
    all = "all"


@app.command()
def fly(
    mission: Annotated[str, typer.Option("--mission", "-m", help="Mission YAML.")] = "perch.yaml",
    condition: Annotated[
        ConditionChoice,
        typer.Option(
            help="Experiment condition (default: the mission's); oracle: SITL only, the true "
            "ring enters the controller's model when fired."
        ),
    ] = ConditionChoice.mission,
    trials: Annotated[int, typer.Option(min=1, max=1000, help="Flights per condition.")] = 1,
    seed: Annotated[
        int, typer.Option(min=0, max=2**32 - 1, help="First seed (SITL launch, noise, operator).")
    ] = 0,
    fast: Annotated[
        bool, typer.Option("--fast/--realtime", help="Lock-step SITL instead of real time.")
    ] = False,
    plan_file: Annotated[Path | None, typer.Option("--plan", help="Pre-launch plan.")] = None,
    out: Annotated[Path | None, typer.Option(help="Folder for logs and figures.")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="Write the results.")] = None,
    characterize: Annotated[
        bool, typer.Option(help="Characterize the ring at the sensor (SITL) and stop.")
    ] = False,
    threads: Annotated[int | None, typer.Option(min=1, help="Planner CPU threads.")] = 1,
) -> None:
    """Fly the perch with the real-time NMPC: the simulated glider, or the real one."""
    m = _load(mission, {})
    from vpm_taichi import runtime

    runtime.init("cpu", "f32", None if fast else 1)
    from vpm_taichi import figures, flight, recording, scenarios

    if characterize:
        from vpm_taichi.sitl import characterize_ring

        try:
            ch = characterize_ring(m, shots=max(trials, 5), seed=seed)
        except ValueError as err:
            fail(str(err))
        typer.echo(
            "ring centre relative to the sensor at the trigger: "
            f"offset_from_sensor: [{ch['offset_from_sensor'][0]:.4f}, "
            f"{ch['offset_from_sensor'][1]:.4f}] (std {ch['std'][1]:.4f} m over "
            f"{ch['shots']} shots) — put it in the mission's disturbance section"
        )
        return
    if m.backend == "hardware" and (
        trials > 1 or condition in (ConditionChoice.all, ConditionChoice.oracle)
    ):
        fail("--trials and --condition all/oracle are for backend: sim")
    conds = (
        list(flight.CONDITIONS)
        if condition is ConditionChoice.all
        else [m.condition if condition is ConditionChoice.mission else condition.value]
    )
    if any(c != "undisturbed" for c in conds) and m.disturbance is None:
        fail(f"condition {conds[-1]}: mission {mission} has no disturbance section")
    stamp = _run_stamp()
    out_dir = out or LOG_DIR / f"fly-{stamp}"
    if out_dir.exists() and not out_dir.is_dir():
        fail(f"--out {out_dir}: is a file; give a folder")
    sim = scenarios.simulator_for(m)
    from vpm_taichi import perching
    from vpm_taichi.controller import plan_is_finite
    from vpm_taichi.hardware import HardwareError

    # SIGTERM ends a flight as Ctrl-C does (neutral, log, summary), with exit 1.
    def _terminate(signum, frame):
        raise flight.FlightInterrupted("SIGTERM")

    previous = signal.signal(signal.SIGTERM, _terminate)
    hw: dict = {}
    try:
        if m.backend == "hardware":  # before planning: a missing port costs seconds
            typer.echo("checking the relay and the motion capture ...", err=True)
            try:
                hw["link"], hw["mocap"] = flight.connect_hardware(m)
            except HardwareError as err:
                fail(f"cannot start the flight: {err}", 1)
        if plan_file is not None:
            plan0 = _load_plan(plan_file)
        else:
            typer.echo("planning the perch before launch ...", err=True)
            plan0 = flight.offline_plan(m, perching.PerchPlanner(sim, m.perch_settings()))
            if not plan_is_finite(plan0):
                fail(
                    f"mission {mission}: the pre-launch plan is not finite (its rollouts "
                    "diverge): check the glider and simulation sections"
                )
    except (KeyboardInterrupt, flight.FlightInterrupted) as err:
        for part in hw.values():
            part.close()
        signal.signal(signal.SIGTERM, previous)
        name = getattr(err, "signal_name", "Ctrl-C")
        fail(f"interrupted ({name}) before launch: nothing was flown", _exit_code(err))
    results: dict[str, list] = {c: [] for c in conds}
    failure = None
    for c in conds:
        for i in range(trials):
            log = flight.fly(
                m,
                condition=c,
                seed=seed + i,
                fast=fast,
                plan=plan0,
                threads=threads,
                link=hw.get("link"),
                mocap=hw.get("mocap"),
                on_armed=lambda msg: typer.echo(msg, err=True),
            )
            results[c].append(log)
            path = out_dir / f"{c}-{i:02d}.rrd"
            try:
                rec = recording.open_recording(path, blueprint=recording.flight_blueprint())
                recording.log_flight(rec, log, sim.glider_params, sim.layout)
                recording.close_recording(rec)
            except (OSError, RuntimeError) as err:
                fail(f"--out {out_dir}: cannot write ({getattr(err, 'strerror', None) or err})", 1)
            rs, ls = log.replan_stats(), log.loop_stats()
            extra = f", loop {ls['rate_hz']:.0f} Hz ± {ls['jitter_ms_std']:.1f} ms" if ls else ""
            trig = f"{log.trigger_t:.3f} s" if log.trigger_t is not None else "-"
            acc = [r for r in log.replans if r.accepted]
            pred = (
                f"; last plan J {acc[-1].cost:.3f}, "
                f"predicted {100 * acc[-1].predicted_error:.1f} cm"
                if acc
                else ""
            )
            typer.echo(
                f"{c:>13} trial {i:2d} (seed {seed + i}): final error "
                f"{100 * log.final_error:6.1f} cm{pred}; trigger {trig}; replans "
                f"{rs['answered']}/{rs['requested']}, late {rs['late']}{extra}; log {path}"
            )
            if log.aborted and (log.fatal or m.backend == "hardware"):
                failure = log
                break
            if log.aborted:
                typer.echo(f"{'':>13} trial {i:2d} aborted: {log.aborted}")
        if failure:
            break
    signal.signal(signal.SIGTERM, previous)
    summary = {"mission": mission, "fast": fast, "trials": trials, "conditions": {}}
    typer.echo("condition       median   mean    std [cm]   late replans")
    for c, logs in results.items():
        e = 100 * np.array([f.final_error for f in logs])
        late = [s for f in logs if (s := f.replan_stats()["late_share"]) is not None]
        shown = f"{100 * np.mean(late):.0f}%" if late else "- (none answered)"
        typer.echo(f"{c:>13}  {np.median(e):6.1f} {e.mean():6.1f} {e.std():6.1f}     {shown}")
        summary["conditions"][c] = {
            "final_error_m": [f.final_error for f in logs],
            "median_m": float(np.median(e) / 100),
            "trigger_s": [f.trigger_t for f in logs],
            "injected_s": [f.injected_t for f in logs],
            "ring_fired_s": [f.ring_fired_t for f in logs],
            "replans": [f.replan_stats() for f in logs],
            "predictions": [f.predictions() for f in logs],
            "loop": [f.loop_stats() for f in logs],
            "aborted": [f.aborted for f in logs],
            "loop_rate_hz": [f.loop_stats().get("rate_hz") for f in logs],
        }
    if not failure:
        target = np.asarray(m.planner.target_state)
        figs = figures.experiment_figures(results, target, out_dir, "summary")
        summary["figures"] = [str(p) for p in figs]
        typer.echo("figures: " + ", ".join(str(p) for p in figs))
    first = out_dir / f"{conds[0]}-00.rrd"
    typer.echo(f"logs: {out_dir}\nopen the first flight with: {_rerun_command(first)}")
    if json_path is not None:
        write_json(json_path, summary)
    if failure:
        typer.echo(f"error: flight aborted: {failure.aborted}", err=True)
        code = 130 if failure.interrupted == "SIGINT" else 1
        if failure.hardware_reader:
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)  # the mocap SDK's thread would abort the interpreter at exit
        raise typer.Exit(code)


validate_app = typer.Typer(
    help="Check the model: classical aerodynamics, flight logs.", rich_markup_mode=None
)
app.add_typer(validate_app, name="validate")

missions_app = typer.Typer(
    help="The missions shipped with vpm (any --mission NAME finds them).",
    rich_markup_mode=None,
    invoke_without_command=True,
)
app.add_typer(missions_app, name="missions")


@missions_app.callback()
def missions_list(ctx: typer.Context) -> None:
    """List the shipped missions (`vpm missions show NAME` prints one)."""
    if ctx.invoked_subcommand is not None:
        return
    from vpm_taichi.missions import shipped_missions

    for p in shipped_missions():
        typer.echo(p.name)


@missions_app.command("show")
def missions_show(
    name: Annotated[str, typer.Argument(help="A shipped mission, e.g. perch.yaml.")],
) -> None:
    """Print a shipped mission's YAML (copy it and edit the copy)."""
    from vpm_taichi.missions import shipped_missions

    found = {p.name: p for p in shipped_missions()}
    p = found.get(name) or found.get(f"{name}.yaml")
    if p is None:
        fail(f"mission {name}: not shipped (shipped: {', '.join(found)})")
    typer.echo(p.read_text(encoding="utf-8"), nl=False)


@validate_app.command("theory")
def validate_theory(
    out: Annotated[Path | None, typer.Option(help="Folder for figures and the log.")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="Write the table.")] = None,
) -> None:
    """Wagner, steady thin airfoil, Theodorsen plunge/pitch, vortex pair, Kelvin, convergence."""
    from vpm_taichi import runtime

    runtime.init("cpu", "f64")
    from dataclasses import asdict

    from vpm_taichi import figures, recording, validation

    rep = validation.run_theory()
    typer.echo(
        f"{'case':44} {'quantity':42} {'model':>10} {'reference':>10} {'error':>10} "
        f"{'tolerance':>9}  pass"
    )
    for r in rep.rows:
        typer.echo(
            f"{r.case:44} {r.quantity:42} {r.model:10.4g} {r.reference:10.4g} {r.error:+10.3g} "
            f"{r.tolerance:9.3g}  {_verdict(r)}"
        )
    stamp = _run_stamp()
    out_dir = out or LOG_DIR / f"validate-{stamp}"
    try:
        figs = figures.theory_figures(rep, out_dir, "theory")
        rec = recording.open_recording(out_dir / "theory.rrd")
    except OSError as err:
        fail(f"--out {out_dir}: cannot write ({err.strerror or err})", 1)
    recording.log_theory(rec, rep)
    recording.close_recording(rec)
    typer.echo(
        f"figures: {', '.join(map(str, figs))}\nlog: {_rerun_command(out_dir / 'theory.rrd')}"
    )
    if json_path is not None:
        write_json(json_path, [asdict(r) for r in rep.rows])
    failed = [r for r in rep.rows if r.gate and not r.ok]
    open_ = [r for r in rep.rows if not r.gate and not r.ok]
    if open_:
        typer.echo(f"{len(open_)} reported target(s) not met yet (README: validation)")
    if failed:
        typer.echo(f"error: {len(failed)} case(s) outside tolerance", err=True)
        raise typer.Exit(1)
    typer.echo(f"all {sum(r.gate for r in rep.rows)} checked cases within tolerance")


def _verdict(row) -> str:
    """yes / NO for a checked case; a reported target says whether it is met."""
    if row.gate:
        return "yes" if row.ok else "NO"
    return "target met" if row.ok else "target not met"


@validate_app.command("flight")
def validate_flight(
    logs: Annotated[list[Path], typer.Argument(help="`vpm fly` recordings (.rrd) or CSV files.")],
    mission: Annotated[str, typer.Option("--mission", "-m", help="Mission YAML.")] = "perch.yaml",
    dt: Annotated[
        float | None, typer.Option(help="Replay time step [s] (default: the mission's).")
    ] = None,
    window: Annotated[int, typer.Option(min=5, max=301, help="Savitzky–Golay window.")] = 15,
    out: Annotated[Path | None, typer.Option(help="Folder for the figure and the log.")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="Write the table.")] = None,
) -> None:
    """Body-z acceleration: measured against the VPM and the flat plate (paper §V-C)."""
    m = _load(mission, {} if dt is None else {"simulation.dt": dt})
    from vpm_taichi import flightcheck as fc

    trajs = []
    for p in logs:
        try:
            if p.suffix.lower() == ".csv":
                trajs.append(fc.read_csv(p, m.glider.elevator_rate_max))
            else:
                trajs.append(fc.read_recording(p))
        except fc.FlightDataError as err:
            fail(str(err))
    from vpm_taichi import runtime

    runtime.init("cpu", "f64")
    from vpm_taichi import figures, recording

    try:
        comps = [
            fc.replay(t, m.glider.params(), m.model.params(), m.simulation.dt, window)
            for t in trajs
        ]
    except fc.FlightDataError as err:
        fail(str(err))
    pooled = fc.Comparison(
        "all",
        np.concatenate([c.t for c in comps]),
        np.concatenate([c.measured for c in comps]),
        np.concatenate([c.vpm for c in comps]),
        np.concatenate([c.flat_plate for c in comps]),
    ).stats()
    if not all(math.isfinite(v) for st in pooled.values() for v in (st["mean"], st["std"])):
        fail("the replay's statistics are not finite: the flight data are not a glider's")
    typer.echo(f"{'model':12} {'mean':>8} {'std':>8}   paper mean   paper std   [m/s²], n samples")
    for name, st in pooled.items():
        typer.echo(
            f"{name:12} {st['mean']:+8.2f} {st['std']:8.2f}   {fc.PAPER[name]['mean']:+10.1f} "
            f"{fc.PAPER[name]['std']:11.1f}   n = {st['n']}"
        )
    stamp = _run_stamp()
    out_dir = out or LOG_DIR / f"validate-{stamp}"
    try:
        fig = figures.acceleration_error_figure(comps, out_dir / "flight-acceleration-errors.png")
        rec = recording.open_recording(out_dir / "flight.rrd")
    except OSError as err:
        fail(f"--out {out_dir}: cannot write ({err.strerror or err})", 1)
    recording.log_flight_check(rec, comps)
    recording.close_recording(rec)
    typer.echo(f"figure: {fig}\nlog: {_rerun_command(out_dir / 'flight.rrd')}")
    if json_path is not None:
        per = {c.source: c.stats() for c in comps}
        write_json(json_path, {"pooled": pooled, "per_flight": per, "paper": fc.PAPER})


if __name__ == "__main__":
    app()
