"""The `vpm` commands as functions: each takes parsed options, does the work and returns a
result object (`summary()`: the text it reports, `to_json()`: what `--json` writes).

They live together here, not in the modules of their concepts, because each one joins
several of them (missions, runtime, a simulator or planner, recording, figures): put in
`scenarios` or `perching`, a command would make a computing module import `recording` and
`figures`, and imports point down. cli.py only parses options, calls one of these and prints.
A user's error is a `CommandError` (one line and an exit code), never a traceback.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

LOG_DIR = Path("logs")


class CommandError(Exception):
    """A user's error: a one-line `message` and the exit `code` it ends the command with."""

    def __init__(self, message: str, code: int = 2) -> None:
        super().__init__(message)
        self.message, self.code = message, code
        # a mocap SDK thread is stuck in C++ and would abort the interpreter at exit
        self.stuck_reader = False


def _echo_nothing(line: str) -> None:
    """The default `echo`: a command called from Python prints nothing while it runs."""


def load(mission_path: str, overrides: dict[str, Any]):
    """The mission with command-line overrides; an error names the option it came from
    (`--steps 0` is about --steps, whatever else was given)."""
    from .missions import MissionError, load_mission, parse_mission

    try:
        mission = load_mission(mission_path)
    except MissionError as err:
        raise CommandError(str(err)) from None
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
            why = str(err).split(": ", 1)[1]
            raise CommandError(f"option {option} {overrides[named[0]]}: {why}") from None
        given = ", ".join(f"{k} = {v}" for k, v in overrides.items())
        raise CommandError(f"{err} (with {given})") from None


def load_plan(path: Path):
    """A `vpm plan` file, or a CommandError (truncated, not a plan, not finite)."""
    from .perching import Plan

    try:  # not even a zip archive: NumPy would speak of pickles
        with open(path, "rb") as f:
            zipped = f.read(4) == b"PK\x03\x04"
    except OSError as err:
        raise CommandError(f"--plan {path}: cannot read ({err.strerror or err})") from None
    if not zipped:
        raise CommandError(f"--plan {path}: not a plan file (not an .npz that vpm plan wrote)")
    try:
        plan = Plan.load(path)
    except (
        OSError,
        KeyError,
        ValueError,
        TypeError,  # its metadata is not a mapping, or holds the wrong types
        AttributeError,
        EOFError,
        zipfile.BadZipFile,
        MemoryError,  # an array header declaring more than the machine holds
    ) as err:
        why = str(err)[:80] or type(err).__name__
        if isinstance(err, MemoryError):
            why = "an array's header declares more than this machine's memory"
        raise CommandError(f"--plan {path}: not a readable plan file ({why})") from None
    why = _plan_defect(plan)
    if why is not None:
        raise CommandError(f"--plan {path}: {why}")
    return plan


def _plan_defect(plan) -> str | None:
    """What makes `plan` unfit to fly (a shape, a type, a value), or None. Checked before
    launch: a gain of the wrong shape would otherwise fail in the air."""
    from .glider import NX

    n = plan.u_nominal.shape[0] if plan.u_nominal.ndim == 1 else -1
    shapes = {
        "u_nominal": (plan.u_nominal, (n,)),
        "x_nominal": (plan.x_nominal, (n + 1, NX)),
        "gains": (plan.gains, (n, NX)),
    }
    if n < 1:
        return f"its u_nominal has shape {plan.u_nominal.shape}: no steps to fly"
    if (plan.A is None) != (plan.B is None):
        return "it has one of the fitted A and B, not both"
    if plan.A is not None:
        shapes |= {"A": (plan.A, (n, NX, NX)), "B": (plan.B, (n, NX, 1))}
    for name, (a, shape) in shapes.items():
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            return f"its {name} is not real numbers ({a.dtype})"
        if a.shape != shape:
            return f"its {name} has shape {a.shape}, not {shape} (N = len(u_nominal))"
        if not np.isfinite(a).all():
            return f"its {name} is not finite"
    if not (isinstance(plan.dt, (int, float)) and 1e-4 <= plan.dt <= 0.1):
        return f"time step {plan.dt!r} is not a plan's (1e-4 to 0.1 s)"
    if not 0 <= plan.delay_steps < n:
        return f"its delay of {plan.delay_steps} steps does not fit its {n} steps"
    return None


def rerun_command(path: Path) -> str:
    """The command that opens `path`: the viewer beside this Python when it is there (a venv
    that was not activated), else plain `rerun`."""
    exe = Path(sys.executable).parent / "rerun"
    return f"{exe if exe.exists() else 'rerun'} {path}"


def check_output(option: str, path: Path | None, folder: bool = False) -> None:
    """An output path that cannot be written is a one-line error before any work: a folder
    where a file goes (or a file where a folder goes), a path under a file, something that is
    not a regular file (a device, a pipe), or a folder that takes no file (tried: a
    temporary file is created and removed there; permissions alone say nothing to root)."""
    if path is None:
        return
    if folder and path.exists() and not path.is_dir():
        raise CommandError(f"{option} {path}: is a file; give a folder")
    if not folder and path.is_dir():
        raise CommandError(
            f"{option} {path}: is a folder; give a file name (e.g. {path / 'run.rrd'})"
        )
    if not folder and path.exists() and not path.is_file():
        raise CommandError(f"{option} {path}: is not a regular file")
    # the nearest existing folder (the output folder itself, or a file's) must take a file
    for up in (path, *path.parents) if folder else path.parents:
        if up.exists():
            if not up.is_dir():
                raise CommandError(f"{option} {path}: {up} is a file, not a folder")
            try:
                tempfile.TemporaryFile(dir=up).close()
            except OSError as err:
                raise _cannot_write(option, path, err) from None
            break


def check_paths(
    outputs: dict[str, Path | None],
    inputs: dict[str, Path | str | None] | None = None,
    folders: dict[str, Path | None] | None = None,
) -> None:
    """Outputs that would overwrite each other or an input are one line before any work:
    `--json` naming the `.rrd` replaced the log with the summary, `--json mine.yaml` the
    mission. A file output inside an output folder may not take a name of the kind the run
    writes there (.rrd, figures, tables, missions)."""
    seen: dict[Path, str] = {}
    for option, path in {**(folders or {}), **outputs}.items():
        if path is None:
            continue
        key = Path(path).resolve()
        if key in seen:
            raise CommandError(f"{seen[key]} and {option} name the same path {path}")
        seen[key] = option
    for option, path in (inputs or {}).items():
        if path is None or not Path(path).is_file():
            continue  # a shipped mission's name
        key = Path(path).resolve()
        if key in seen:
            raise CommandError(f"{seen[key]} {path}: is the {option} this command reads")
    for option, path in outputs.items():
        for f_option, folder in (folders or {}).items():
            if path is None or folder is None:
                continue
            inside = Path(folder).resolve() in Path(path).resolve().parents
            if inside and Path(path).suffix in RUN_FILE_SUFFIXES:
                raise CommandError(
                    f"{option} {path}: inside {f_option} {folder}, where the run writes its "
                    f"{Path(path).suffix} files; name it .json or put it elsewhere"
                )


#: What runs write into their output folders.
RUN_FILE_SUFFIXES = (".rrd", ".png", ".pdf", ".svg", ".csv", ".yaml", ".npz")


#: What matplotlib writes here, by suffix.
FIGURE_SUFFIXES = (".png", ".pdf", ".svg")


def _interrupted(err: BaseException, rest: str) -> CommandError:
    """Ctrl-C (exit 130) or SIGTERM (`flight.FlightInterrupted`, exit 1) as the one line
    `interrupted (NAME)` + `rest`."""
    name = getattr(err, "signal_name", "Ctrl-C")
    return CommandError(
        f"interrupted ({name}){rest}", 130 if isinstance(err, KeyboardInterrupt) else 1
    )


def _cannot_write(option: str, path: Path, err: OSError) -> CommandError:
    return CommandError(f"{option} {path}: cannot write ({err.strerror or err})", 1)


def available_memory() -> int | None:
    """MemAvailable [bytes] from /proc/meminfo (None where there is none)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def check_planner_memory(m, iterations: int) -> None:
    """A plan that could not fit in memory is refused before it starts (65 536 samples ×
    600 steps ran 212 s and then failed allocating): MPPI keeps every iteration's K × N
    inputs and costs, and a batch of K rollouts holds its trajectories, loads and vortices."""
    from .rollout import free_slots

    k, n = m.planner.samples, m.planner.horizon_steps
    vpm = m.model.params()
    per_rollout = (n + 1) * 7 + n * 9 + 4 * free_slots(vpm) + 5 * (vpm.bound_vortices + 2)
    need = 8 * k * (iterations * (n + 1) + 2 * per_rollout)
    have = available_memory()
    if have is not None and need > 0.8 * have:
        raise CommandError(
            f"planner.samples {k} × horizon_steps {n} × {iterations} iterations needs about "
            f"{need / 2**30:.3g} GiB; this machine has {have / 2**30:.3g} GiB available"
        )


_RUNS = itertools.count()


def run_stamp() -> str:
    """A name unique to this run: the time, the process id, and a counter within the process
    (two runs started in the same second, in one process or two, never share a log)."""
    n = next(_RUNS)
    return f"{datetime.now().strftime('%Y%m%d-%H%M%S')}-{os.getpid()}" + (f"-{n}" if n else "")


def default_log(kind: str) -> Path:
    return LOG_DIR / f"{kind}-{run_stamp()}.rrd"


# --- simulate -------------------------------------------------------------------------------


@dataclass
class SimulateResult:
    """An open-loop (or plan-flown) run: the summary `--json` writes and the lines printed."""

    record: dict
    final_state: np.ndarray
    diverged: bool
    flown_line: str | None = None

    def summary(self) -> str:
        r = self.record
        lines = [self.flown_line] if self.flown_line else []
        lines.append(
            f"{r['motion']}: {r['steps']} steps of {r['dt']:g} s in {r['wall_time_s']:.2f} s; "
            "final x_g = " + np.array2string(self.final_state, precision=3, separator=", ")
        )
        lines.append(f"log: {r['log']}\nopen it with: {rerun_command(Path(r['log']))}")
        return "\n".join(lines)

    def to_json(self) -> dict:
        return self.record


#: The options each `vpm simulate --motion` reads.
SIMULATE_MOTION_OPTIONS = {
    "glider": (),
    "impulsive": ("--speed", "--alpha-deg"),
    "pitch-ramp": ("--speed", "--pitch-rate-deg", "--pitch-max-deg"),
}


def simulate(
    mission: str = "perch.yaml",
    *,
    motion: str = "glider",
    steps: int | None = None,
    dt: float | None = None,
    speed: float | None = None,
    alpha_deg: float | None = None,
    pitch_rate_deg: float | None = None,
    pitch_max_deg: float | None = None,
    disturbance: bool | None = None,
    plan_file: Path | None = None,
    out: Path | None = None,
    arch: str = "cpu",
    precision: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SimulateResult:
    """Fly the glider open loop (or move the plate: motion "impulsive" / "pitch-ramp"), log
    wake and loads to Rerun. `progress(k, n)` is told each step done. The motion's own
    options default to α 5°, pitch rate 200°/s, final pitch 60°, the speed to the initial
    |v|; an option another motion reads is refused."""
    overrides = {
        k: v
        for k, v in {
            "simulation.steps": steps,
            "simulation.dt": dt,
            "simulation.precision": precision,
        }.items()
        if v is not None
    }
    flown = None
    check_output("--out", out)
    for option, value in (
        ("--speed", speed),
        ("--alpha-deg", alpha_deg),
        ("--pitch-rate-deg", pitch_rate_deg),
        ("--pitch-max-deg", pitch_max_deg),
    ):
        if value is not None and not math.isfinite(value):
            raise CommandError(f"{option} {value}: not a finite number")
    given = {
        "--speed": speed,
        "--alpha-deg": alpha_deg,
        "--pitch-rate-deg": pitch_rate_deg,
        "--pitch-max-deg": pitch_max_deg,
    }
    for option, value in given.items():
        if value is not None and option not in SIMULATE_MOTION_OPTIONS[motion]:
            raise CommandError(f"{option} does not apply to --motion {motion}")
    for option, value, lo, hi in (
        ("--alpha-deg", alpha_deg, -90.0, 90.0),
        ("--pitch-max-deg", pitch_max_deg, -90.0, 90.0),
        ("--pitch-rate-deg", pitch_rate_deg, -1e4, 1e4),
    ):
        if value is not None and not lo <= value <= hi:
            raise CommandError(f"{option} {value}: must be in [{lo:g}, {hi:g}]")
    if pitch_rate_deg == 0.0:
        raise CommandError("--pitch-rate-deg 0: the ramp would never start")
    alpha_deg = 5.0 if alpha_deg is None else alpha_deg
    pitch_rate_deg = 200.0 if pitch_rate_deg is None else pitch_rate_deg
    pitch_max_deg = 60.0 if pitch_max_deg is None else pitch_max_deg
    if plan_file is not None:
        flown = load_plan(plan_file)
        if motion != "glider":
            raise CommandError(
                "--plan flies the glider: it cannot be combined with a prescribed --motion"
            )
        if dt is not None and abs(dt - flown.dt) > 1e-12:
            raise CommandError(
                f"--dt {dt}: the plan was made with dt = {flown.dt} and its gains need it"
            )
        overrides["simulation.dt"] = flown.dt
        overrides["simulation.steps"] = steps or len(flown.u_nominal)
    m = load(mission, overrides)
    if disturbance and m.disturbance is None:
        raise CommandError(f"--disturbance: mission {mission} has no disturbance section")
    ring = m.disturbance if disturbance is not False else None
    sim_cfg = m.simulation
    if speed is not None and not (0 < speed <= 100):
        raise CommandError(f"--speed: must be in (0, 100] m/s, got {speed}")

    from . import runtime

    runtime.init(arch, sim_cfg.precision)
    from . import recording, scenarios
    from .glider import XDOT, ZDOT

    sim = scenarios.simulator_for(m)
    x0 = np.asarray(sim_cfg.initial_state, float)
    u = kin = None
    n = sim_cfg.steps
    v = speed if speed is not None else float(np.hypot(x0[XDOT], x0[ZDOT]))
    law = None
    if flown is not None:
        if n > len(flown.u_nominal):
            raise CommandError(f"--steps {n}: the plan covers {len(flown.u_nominal)} steps")
        law = flown.feedback_law()
        u = np.zeros(n)
    elif motion == "glider":
        u = scenarios.elevator_rates(sim_cfg.elevator_rate_schedule, n, sim_cfg.dt)
    elif v <= 0:
        raise CommandError("prescribed motion needs a speed > 0 (--speed)")
    # Prescribed: n + 1 samples, the last the plate's state after the n steps (the final).
    elif motion == "impulsive":
        kin = scenarios.impulsive_start(v, math.radians(alpha_deg), n + 1, sim_cfg.dt)
    else:
        kin = scenarios.pitch_ramp(
            v, math.radians(pitch_rate_deg), math.radians(pitch_max_deg), n + 1, sim_cfg.dt
        )

    log_path = out or default_log("simulate")
    try:
        rec = recording.open_recording(log_path)
    except OSError as err:
        raise _cannot_write("--out", log_path, err) from None
    t0 = time.perf_counter()
    result = scenarios.run(
        sim,
        x0,
        elevator_rate=u,
        kinematics=None if kin is None else kin[:n],
        feedback=law,
        disturbance=ring,
        progress=(lambda k: progress(k, n)) if progress else None,
    )
    wall = time.perf_counter() - t0
    recording.log_run(rec, result, sim.glider_params, sim.layout)
    recording.close_recording(rec)

    r = result.result
    final = r.traj[0, -1] if kin is None else kin[n]
    flown_line = None
    if flown is not None:
        from .perching import position_error

        tgt = np.asarray(m.planner.target_state)
        flown_line = (
            f"flew {plan_file} closed loop: final distance to x_d "
            f"{100 * position_error(r.traj[0], tgt):.1f} cm (plan's nominal: "
            f"{100 * position_error(flown.x_nominal, tgt):.1f} cm)"
        )
    record = {
        "mission": str(mission),
        "motion": motion,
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
    return SimulateResult(record, final, not np.isfinite(r.traj).all(), flown_line)


# --- bench ----------------------------------------------------------------------------------


@dataclass
class BenchReport:
    """`vpm bench`: the table rows (printed as they come) and the replan cycle."""

    result: Any  # bench.BenchResult
    summary_lines: list[str] = field(default_factory=list)

    def summary(self) -> str:
        return "\n".join(self.summary_lines)

    def to_json(self) -> dict:
        payload = asdict(self.result)
        for row, r in zip(payload["rows"], self.result.rows, strict=True):
            row["speedup"] = r.speedup
        return payload


def bench(
    mission: str = "perch.yaml",
    *,
    arch: str = "cpu",
    threads: int | None = None,
    steps: int = 80,
    repeats: int = 7,
    batches: str = "1,128,256,512,1024",
    pair_kernel: str | None = None,
    echo: Callable[[str], None] = _echo_nothing,
) -> BenchReport:
    """Time batched f32 rollouts against the paper's table and the NumPy reference; the
    header and each row go to `echo` as they are measured, the rest is the summary.
    `pair_kernel` ("fast" | "exact") replaces the mission's `model.pair_kernel`."""
    try:
        sizes = [int(b) for b in batches.split(",")]
    except ValueError:
        raise CommandError(
            f"--batches: expected comma-separated integers, got {batches!r}"
        ) from None
    if not sizes or min(sizes) < 1 or max(sizes) > 65536:
        raise CommandError(f"--batches: sizes must be in [1, 65536], got {batches!r}")
    overrides: dict[str, object] = {"model.max_wake_particles": 60, "simulation.precision": "f32"}
    if pair_kernel is not None:
        overrides["model.pair_kernel"] = pair_kernel
    m = load(mission, overrides)
    from . import runtime

    runtime.init(arch, "f32", threads, offline_cache=False)  # measure a real JIT compile
    from . import bench as B
    from . import perching, scenarios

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
        "pair_kernel": sim.pair_kernel,
    }
    result = B.BenchResult(
        machine=B.machine_description(),
        arch=arch,
        threads=threads,
        precision="f32",
        settings=settings,
        first_call_s=first_call,
    )
    echo(f"machine: {result.machine}; taichi arch {arch}, threads {threads or 'all'}")
    echo("model: " + ", ".join(f"{k}={v}" for k, v in settings.items()))
    echo(f"first call (JIT compile, no offline cache): {first_call:.2f} s")
    echo(
        f"{'B':>5} {'ms (median)':>12} {'ms (min)':>9} {'CPU ms':>9} {'paper ms':>9}"
        f" {'steps/s':>10} {'pairs/s':>9} {'numpy ms':>9} {'speed-up':>8}"
    )

    def show(r: B.BenchRow) -> None:
        paper = f"{r.paper_ms:.1f}" if r.paper_ms is not None else "-"
        npy = f"{r.numpy_ms:.0f}" if r.numpy_ms is not None else "-"
        sp = f"{r.speedup:.0f}x" if r.speedup is not None else "-"
        echo(
            f"{r.batch:>5} {r.ms_median:>12.2f} {r.ms_min:>9.2f} {r.cpu_ms_min:>9.2f} {paper:>9} "
            f"{r.model_steps_per_s:>10.3g} {r.pairs_per_s:>9.3g} {npy:>9} {sp:>8}"
        )

    result.rows = B.run(sim, x0, base, sizes, repeats, progress=show)
    result.pair_ceiling_per_s = B.pair_ceiling(pair_kernel=sim.pair_kernel)
    floor = {r.batch: r.pairs_per_s * r.ms_median / result.pair_ceiling_per_s for r in result.rows}
    lines = [
        f"pair-loop ceiling (bare regularized gather, B=256, 64 sources): "
        f"{result.pair_ceiling_per_s:.3g} pairs/s; at that rate the live pairs alone take "
        + ", ".join(f"B={b}: {ms:.1f} ms" for b, ms in floor.items())
    ]
    planner = perching.PerchPlanner(sim, m.perch_settings())
    n = m.planner.horizon_steps
    mean = scenarios.elevator_rates(m.simulation.elevator_rate_schedule, n, sim.dt)
    result.replan = B.replan_cycle(planner, sim.initial_state(x0), mean)
    rp, k = result.replan, m.planner.samples
    cycle = m.planner.iterations * rp.mppi_iteration_s + rp.fit_rollouts_s + rp.fit_and_riccati_s
    lines.append(
        f"replan cycle: one MPPI iteration ({k} x {n} steps) {1e3 * rp.mppi_iteration_s:.1f} ms;"
        f" policy: {m.policy.samples} fit rollouts {1e3 * rp.fit_rollouts_s:.1f} ms, "
        f"least-squares fit + Riccati {1e3 * rp.fit_and_riccati_s:.1f} ms (paper: 9 ms); "
        f"{m.planner.iterations} iterations + policy = "
        f"{1e3 * cycle:.0f} ms per replan (budget 100 ms at 10 Hz)"
    )
    return BenchReport(result, lines)


# --- plan -----------------------------------------------------------------------------------


@dataclass
class PlanReport:
    """`vpm plan`: the plan written, its log, and the summary `--json` writes."""

    record: dict
    lines: list[str]

    def summary(self) -> str:
        return "\n".join(self.lines)

    def to_json(self) -> dict:
        return self.record


def plan(
    mission: str = "perch.yaml",
    *,
    iterations: int | None = None,
    out: Path | None = None,
    log: Path | None = None,
    sweep: bool = False,
    sweep_points: int | None = None,
    figure: Path | None = None,
    arch: str = "cpu",
    threads: int | None = None,
    workers: int | None = None,
    ray_address: str | None = None,
    sweep_states: Sequence[str] = ("xdot",),
    sweep_ranges: Sequence[tuple[float, float] | str] | None = None,
) -> PlanReport:
    """Plan the perch (MPPI over VPM rollouts) and its least-squares TVLQR policy; save the
    plan (.npz) and its Rerun log, and with `sweep` the initial-condition sweep over each of
    `sweep_states` (perching.SWEEP_STATES: xdot, zdot, theta, z) and its figure;
    `sweep_ranges` one (lo, hi) or "LO,HI" per state, or each state's default (ẋ [6, 8] m/s,
    the others the nominal's initial value ± 1 m/s, 0.1 rad, 0.1 m). `workers` /
    `ray_address`: the sweep's points in chunks on Ray (`campaign`), the same rows as the
    serial sweep's."""
    if not sweep:
        for option, given in (("--figure", figure), ("--sweep-points", sweep_points)):
            if given is not None:
                raise CommandError(f"{option} is the sweep's: give --sweep")
    sweep_points = 21 if sweep_points is None else sweep_points
    slices = _sweep_slices(sweep_states, sweep_ranges) if sweep else []
    distributed = workers is not None or ray_address is not None
    if distributed:
        if not sweep:
            raise CommandError("--workers and --ray-address distribute the --sweep: give --sweep")
        if arch != "cpu":
            raise CommandError("--workers: the workers run Taichi on the CPU; give --arch cpu")
        from .campaign import CampaignError, import_ray

        try:
            import_ray()
        except CampaignError as err:
            raise CommandError(err.message, err.code) from None
    m = load(mission, {})
    for option, path in (("--out", out), ("--log", log), ("--figure", figure)):
        check_output(option, path)
    if out is not None and out.suffix != ".npz":  # NumPy adds it: the file it will write
        out = out.with_name(out.name + ".npz")
    named = [p.resolve() for p in (out, log, figure) if p is not None]
    if len(set(named)) < len(named):  # one would overwrite another
        raise CommandError("--out, --log and --figure must name different files")
    if figure is not None and figure.suffix.lower() not in FIGURE_SUFFIXES:
        raise CommandError(f"--figure {figure}: give a {', '.join(FIGURE_SUFFIXES)} file name")
    from . import runtime

    runtime.init(arch, "f32", threads)
    from . import perching, recording, scenarios
    from .controller import plan_is_finite

    # The cluster is joined before planning: a wrong --ray-address costs no planning time.
    pool = _open_pool(workers, ray_address) if distributed else None
    try:
        sim = scenarios.simulator_for(m)
        planner = perching.PerchPlanner(sim, m.perch_settings())
        x0 = np.asarray(m.simulation.initial_state, float)
        base = sim.initial_state(x0)
        ring = perching.ring_from(m.disturbance, sim.dt)
        n = m.planner.horizon_steps
        mean0 = scenarios.elevator_rates(m.simulation.elevator_rate_schedule, n, sim.dt)
        its = iterations or m.planner.offline_iterations
        check_planner_memory(m, its)
        result = planner.plan(base, mean0, ring, iterations=its)
        if not plan_is_finite(result):  # `vpm simulate --plan` and `vpm fly` refuse it
            raise CommandError(
                f"mission {mission}: the plan is not finite (its rollouts diverge): check the "
                "glider and simulation sections; nothing was saved"
            )
        last = result.mppi.iterations[-1]
        sample_traj = planner.rollouts(base, last.samples, ring).traj
        stamp = run_stamp()
        out = out or LOG_DIR / f"plan-{stamp}.npz"
        log = log or LOG_DIR / f"plan-{stamp}.rrd"
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            result.save(out)
            rec = recording.open_recording(log)
        except OSError as err:
            raise CommandError(f"cannot write {err.filename}: {err.strerror}", 1) from None
        recording.log_plan(rec, result, sample_traj, last.costs, sim.glider_params, sim.layout)

        t = result.timings
        err = result.final_error(planner.target)
        hist = result.cost_history
        k = planner.settings.mppi.samples
        xf = np.array(err["final_state"])
        lines = [
            f"MPPI: {its} iterations x {k} samples x {n} steps in {t['mppi_s']:.2f} s "
            f"({1e3 * t['mppi_s'] / its:.0f} ms per iteration)",
            "terminal cost J per iteration: "
            + " ".join(f"{c:.3g}" for c in hist[:: max(1, len(hist) // 12)])
            + f" ... {hist[-1]:.3g}",
            "nominal final state [x, z, θ, φ, ẋ, ż, θ̇] = "
            + np.array2string(xf, precision=3, separator=", ")
            + f"; position error {100 * err['position_m']:.1f} cm, pitch error "
            f"{math.degrees(err['pitch_rad']):+.1f}° (x_d = "
            + np.array2string(planner.target, precision=3, separator=", ")
            + ")",
            f"policy: {planner.settings.policy.samples} rollouts "
            f"{1e3 * t['fit_rollouts_s']:.1f} ms, least-squares fit {1e3 * t['fit_s']:.1f} ms, "
            f"Riccati {1e3 * t['riccati_s']:.1f} ms; "
            f"fit residual (RMS acceleration) median {np.median(result.fit_residual):.3g}",
        ]
        record = {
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
            grids = []
            for spec, span in slices:
                lo, hi = span or spec.default_range(float(result.x_nominal[0, spec.index]))
                grids.append((spec, lo, hi, np.linspace(lo, hi, sweep_points)))
            if distributed:
                items = [(spec.name, values) for spec, _, _, values in grids]
                sweeps = _sweep_distributed(pool, m, result, fd_gains, items)
            else:
                sweeps = [
                    perching.sweep_initial_state(
                        planner, base, result, fd_gains, spec.name, values, ring
                    )
                    for spec, _, _, values in grids
                ]
            from . import figures

            summaries = []
            for (spec, lo, hi, _), sw in zip(grids, sweeps, strict=True):
                recording.log_sweep(rec, sw)
                fig = _sweep_figure_path(figure, stamp, spec.name, len(grids))
                try:
                    figures.sweep_figure(sw, fig)
                except OSError as err:  # e.g. a folder it may not write in: the plan is kept
                    recording.close_recording(rec)
                    raise _cannot_write("--figure", fig, err) from None
                lines.append(
                    f"sweep of initial {spec.symbol} over [{lo:g}, {hi:g}] {spec.unit} "
                    f"({sweep_points} points), closed loop:"
                )
                digits = 2 if spec.unit == "m/s" else 3

                def span(roa, digits: int = digits, unit: str = spec.unit) -> str:
                    return f"[{roa[0]:.{digits}f}, {roa[1]:.{digits}f}] {unit}" if roa else "none"

                for name in sw.cost:
                    cost = np.asarray(sw.cost[name], float)
                    lost = int((~np.isfinite(cost)).sum())
                    median = np.median(cost[np.isfinite(cost)]) if lost < len(cost) else math.nan
                    diverged = f" ({lost} of {len(cost)} diverged)" if lost else ""
                    lines.append(
                        f"  {name:>9}: median cost {median:.3g}{diverged}; region of "
                        f"attraction for < 5 cm to x_d {span(sw.roa(name))}, to the nominal's end "
                        f"{span(sw.roa(name, tracking=True))}"
                    )
                lines.append(f"figure: {fig}")
                summaries.append((sw.summary(), str(fig)))
            record["sweep"], record["figure"] = summaries[0]
            if len(summaries) > 1:
                record["sweeps"] = [sm for sm, _ in summaries]
                record["figures"] = [f for _, f in summaries]
        recording.close_recording(rec)
        lines.append(f"plan: {out}\nlog: {log}\nopen it with: {rerun_command(log)}")
        return PlanReport(record, lines)
    finally:
        if pool is not None:
            pool.close()


@dataclass
class RingBound:
    """`vpm plan --ring-bound`: what knowing the ring can gain at best, flown in the truth."""

    record: dict

    def summary(self) -> str:
        r = self.record
        rows = [
            f"offline bound (plans of {r['samples']} samples x {r['iterations']} iterations, "
            f"flown open loop in the truth at {1e3 * r['truth_dt']:g} ms, ring fired at "
            f"{r['fire_s']:.3f} s):"
        ]
        for name, v in r["plans"].items():
            rows.append(
                f"  {name:>28}: final error {100 * v['truth_m']:5.1f} cm with the ring "
                f"(its model predicted {100 * v['model_m']:5.1f} cm)"
            )
        rows.append(
            f"knowing the ring from the trigger + planning latency ({r['act_s']:.3f} s) gains "
            f"{100 * r['gain_m']:.1f} cm over the ring-blind plan"
        )
        return "\n".join(rows)

    def to_json(self) -> dict:
        return self.record


def ring_bound(
    mission: str, *, samples: int = 1024, iterations: int = 30, threads: int | None = None
) -> RingBound:
    """Plan the perch blind to the ring and knowing it (from launch, and only from when the
    trigger and a replan could act), each flown open loop in the truth with the ring fired
    at its nominal time: the most a ring-aware controller can gain with this setup."""
    m = load(mission, {})
    if m.disturbance is None:
        raise CommandError("--ring-bound needs a mission with a disturbance section")
    from . import runtime

    runtime.init("cpu", "f32", threads)
    from dataclasses import replace

    from . import perching, scenarios
    from .sitl import fly_open_loop

    sim = scenarios.simulator_for(m)
    s = m.perch_settings()
    s = replace(s, mppi=replace(s.mppi, samples=samples))
    d = m.disturbance
    x0 = np.asarray(m.simulation.initial_state, float)
    mean0 = scenarios.elevator_rates(m.simulation.elevator_rate_schedule, s.horizon_steps, sim.dt)
    prefix = np.zeros(perching.delay_steps(m.controller.link_latency_s, sim.dt))
    ring = perching.ring_from(d, sim.dt)
    # the trigger fires when the centre is `offset` short of the sensor (one reading late)
    travel = math.dist(d.center, d.sensor_position) - math.hypot(*d.offset_from_sensor)
    heard = d.inject_time + max(travel, 0.0) / d.speed + 0.01
    act = max(heard, 0.0) + m.controller.planning_latency_s  # heard on the launcher: at launch
    k_act = int(math.ceil(act / sim.dt - 1e-9))
    setup = m.world_setup()
    target = np.asarray(s.target_state)

    def error(x) -> float:
        return float(math.hypot(x[0] - target[0], x[1] - target[1]))

    plans = {}
    blind = perching.PerchPlanner(sim, s).plan(
        sim.initial_state(x0), mean0, None, iterations=iterations, prefix=prefix
    )
    cases = {
        "ring-blind": None,
        "ring-aware from launch": (mean0, prefix),
        "ring-aware from the trigger": (blind.warm_start, blind.warm_start[:k_act]),
    }
    for name, case in cases.items():
        p = blind
        if case is not None:
            p = perching.PerchPlanner(sim, s).plan(
                sim.initial_state(x0), case[0], ring, iterations=iterations, prefix=case[1]
            )
        u = p.warm_start
        predicted = perching.PerchPlanner(sim, s).rollouts(sim.initial_state(x0), u[None], ring)
        plans[name] = {
            "truth_m": error(fly_open_loop(setup, u, sim.dt, d.inject_time)),
            "model_m": error(predicted.traj[0, -1]),
        }
    gain = plans["ring-blind"]["truth_m"] - plans["ring-aware from the trigger"]["truth_m"]
    return RingBound(
        {
            "mission": mission,
            "samples": samples,
            "iterations": iterations,
            "truth_dt": setup.config.truth_dt,
            "fire_s": d.inject_time,
            "act_s": k_act * sim.dt,
            "plans": plans,
            "gain_m": gain,
        }
    )


def _sweep_range(spec, given: tuple[float, float] | str) -> tuple[float, float]:
    """One --sweep-range: (lo, hi) or "LO,HI", finite and lo < hi."""
    try:
        lo, hi = (float(v) for v in given.split(",")) if isinstance(given, str) else given
    except ValueError:
        raise CommandError(f"--sweep-range for {spec.name}: give LO,HI, got {given!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise CommandError(f"--sweep-range for {spec.name}: need finite LO < HI, got {lo} {hi}")
    a, b = spec.limits
    if lo < a or hi > b:  # beyond them every rollout diverges: a sweep of NaN costs
        raise CommandError(
            f"--sweep-range for {spec.name}: within [{a:g}, {b:g}] {spec.unit}, got {lo:g},{hi:g}"
        )
    return float(lo), float(hi)


def _sweep_slices(
    states: Sequence[str], ranges: Sequence[tuple[float, float] | str] | None
) -> list[tuple[Any, tuple[float, float] | None]]:
    """(perching.SweepState, its (lo, hi) or None for the default) per `--sweep-state`; a
    bad name, a repeated one, a range count other than the states' or an empty range is a
    CommandError."""
    from .perching import sweep_state

    states = list(states) or ["xdot"]
    specs = []
    for name in states:
        try:
            specs.append(sweep_state(name))
        except KeyError as err:
            raise CommandError(f"--sweep-state: {err.args[0]}") from None
    if len(set(states)) < len(states):
        raise CommandError(f"--sweep-state: each state once ({', '.join(states)})")
    if not ranges:
        return [(spec, None) for spec in specs]
    if len(ranges) != len(specs):
        raise CommandError(
            f"--sweep-range: one LO,HI per --sweep-state ({len(specs)} states, "
            f"{len(ranges)} ranges)"
        )
    return [(spec, _sweep_range(spec, r)) for spec, r in zip(specs, ranges, strict=True)]


def _sweep_figure_path(figure: Path | None, stamp: str, state: str, count: int) -> Path:
    """The sweep figure: --figure or logs/sweep-STAMP.png; with several states one per
    state, the state's name before the suffix."""
    path = figure or LOG_DIR / f"sweep-{stamp}.png"
    return path if count == 1 else path.with_name(f"{path.stem}-{state}{path.suffix}")


def _describe_chunk(item: tuple[str, np.ndarray]) -> str:
    from .perching import SWEEP_STATES

    spec, values = SWEEP_STATES[item[0]], item[1]
    return f"sweep chunk {spec.symbol}0 = {values[0]:.3f}..{values[-1]:.3f} {spec.unit}"


def _sweep_distributed(pool, m, plan, fd_gains, items) -> list:
    """The sweeps' points, (state, values) per slice, in one chunk per worker per slice on
    the Ray `pool`; one perching.Sweep per slice, merged in order."""
    from .campaign import CampaignError, merge_sweeps, ordered, sweep_chunk, sweep_chunks

    tasks = [
        (k, (state, c))
        for k, (state, values) in enumerate(items)
        for c in sweep_chunks(values, pool.workers)
    ]
    try:
        parts = ordered(
            pool, sweep_chunk, (m, plan, fd_gains), [t for _, t in tasks], describe=_describe_chunk
        )
    except CampaignError as err:
        raise CommandError(err.message, err.code) from None
    return [
        merge_sweeps([p for (j, _), p in zip(tasks, parts, strict=True) if j == k])
        for k in range(len(items))
    ]


# --- fly ------------------------------------------------------------------------------------


@dataclass
class RingCharacterization:
    """`vpm fly --characterize`: the ring's speed (two sensors), Γ (the trigger sensor's
    peak) and where its centre was at the trigger, each with its spread over the shots."""

    record: dict
    model_circulation: float  # Γ the mission's ring model gives for the measured speed

    def summary(self) -> str:
        ch = self.record
        off, std = ch["offset_from_sensor"], ch["std"]
        return "\n".join(
            [
                f"ring characterized over {ch['shots']} shots (mean ± std)"
                + (
                    f", {ch['dropped']} dropped (a sensor missed the ring):"
                    if ch["dropped"]
                    else ":"
                ),
                f"  speed {ch['speed']:.3f} ± {ch['speed_std']:.3f} m/s "
                f"(two sensors {ch['baseline_m']:g} m apart)",
                f"  centre at the trigger, from the sensor: ({off[0]:+.4f} ± {std[0]:.4f}, "
                f"{off[1]:+.4f} ± {std[1]:.4f}) m",
                f"  Γ from the peak pressure {ch['circulation']:.3f} ± "
                f"{ch['circulation_std']:.3f} m²/s (the ring model's Γ at that speed: "
                f"{self.model_circulation:.3f})",
                "the mission's disturbance section takes:",
                f"  speed: {ch['speed']:.3f}",
                f"  offset_from_sensor: [{off[0]:.4f}, {off[1]:.4f}]",
            ]
        )

    def to_json(self) -> dict:
        return self.record


#: The fewest shots a characterization fires: its spread needs several.
MIN_SHOTS = 5


def characterize(
    mission: str = "perch.yaml", *, trials: int = 1, seed: int = 0, fast: bool = False
) -> RingCharacterization:
    """Fire the mission's ring in SITL (`trials` shots, at least 5; the default 1 is 5) and
    locate it at the trigger."""
    if 1 < trials < MIN_SHOTS:  # raised to 5 without a word before
        raise CommandError(
            f"--trials {trials}: a characterization fires at least {MIN_SHOTS} shots"
        )
    m = load(mission, {})
    from . import runtime

    runtime.init("cpu", "f32", None if fast else 1)
    from .sitl import characterize_ring

    try:
        record = characterize_ring(
            m.world_setup(),
            m.controller.trigger_threshold_pa,
            m.controller.trigger_baseline_tau_s,
            shots=max(trials, MIN_SHOTS),
            seed=seed,
        )
    except ValueError as err:
        raise CommandError(str(err)) from None
    from .model import ring_pair

    r = m.disturbance.ring()
    gamma = ring_pair(r.model, r.cut, record["speed"], r.separation, r.core_radius)[0]
    return RingCharacterization(record, gamma)


@dataclass
class FlyReport:
    """`vpm fly`: the flight logs per condition, the figures, and the flight that failed."""

    mission: str
    fast: bool
    trials: int
    results: dict[str, list]  # condition -> [flight.FlightLog]
    out_dir: Path
    figures: list[Path] | None
    failure: Any = None  # the flight.FlightLog that ended the run, if one did

    @property
    def exit_code(self) -> int:
        """0; 130 for a flight ended by Ctrl-C, 1 for any other failure."""
        if self.failure is None:
            return 0
        return 130 if self.failure.interrupted == "SIGINT" else 1

    def summary(self) -> str:
        from .stats import median_ci

        lines = [
            "condition      median [95% CI]        mean ± std [cm]   paired vs uncompensated"
            "          late replans"
        ]
        paired = self._paired()
        for c, logs in self.results.items():
            every = 100 * np.array([f.final_error for f in logs])
            e = every[np.isfinite(every)]  # a flight aborted on its first frame has none
            med, lo, hi = median_ci(e)
            late = [s for f in logs if (s := f.replan_stats()["late_share"]) is not None]
            shown = f"{100 * np.mean(late):.0f}%" if late else "- (none answered)"
            vs = "-"
            if c in paired:
                p = paired[c]
                lo_d, hi_d = p["delta_ci_m"]
                vs = (
                    f"better on {p['wins']}/{p['seeds']}, median Δ {100 * p['median_delta_m']:+.1f}"
                    + (f" [{100 * lo_d:+.1f}, {100 * hi_d:+.1f}]" if math.isfinite(lo_d) else "")
                )
            missing = len(every) - len(e)
            mean, std = (e.mean(), e.std()) if len(e) else (math.nan, math.nan)
            ci = f"[{lo:5.1f}, {hi:5.1f}]" if math.isfinite(lo) else "[  -,     -]"  # n < 6
            lines.append(
                f"{c:>13}  {med:6.1f} {ci}   {mean:6.1f} ± {std:5.1f}"
                f"     {vs:<32} {shown}"
                + (f"  ({missing} of {len(every)} with no final error: aborted)" if missing else "")
            )
        if self.figures is not None:
            lines.append("figures: " + ", ".join(str(p) for p in self.figures))
        first = self.out_dir / f"{next(iter(self.results))}-00.rrd"
        lines.append(f"logs: {self.out_dir}\nopen the first flight with: {rerun_command(first)}")
        return "\n".join(lines)

    def _paired(self) -> dict:
        """Compensated and oracle against uncompensated, seed by seed (the same seeds fly
        every condition: the same launch, mocap and pressure noise draws, and the disturbed
        ones the same firing time)."""
        from .stats import paired_by_seed, paired_difference_ci, paired_wins

        base = self.results.get("uncompensated")
        out = {}
        for c in ("compensated", "oracle"):
            if base is None or c not in self.results:
                continue
            e, b = paired_by_seed(
                {f.seed: f.final_error for f in self.results[c]},
                {f.seed: f.final_error for f in base},
            )
            if not e.size:
                continue
            wins, n = paired_wins(e, b)
            med, lo, hi = paired_difference_ci(e, b)
            out[c] = {
                "wins": wins,
                "seeds": n,
                "median_delta_m": med,
                "delta_ci_m": [lo, hi],
                # over the paired seeds (the conditions' own medians when none is left out)
                "median_ratio": float(np.median(e) / np.median(b)) if np.median(b) > 0 else None,
            }
        return out

    def to_json(self) -> dict:
        from .stats import median_ci

        summary = {"mission": self.mission, "fast": self.fast, "trials": self.trials}
        conditions = {}
        for c, logs in self.results.items():
            e = np.array([f.final_error for f in logs])
            med, lo, hi = median_ci(e[np.isfinite(e)])
            conditions[c] = {
                "seeds": [f.seed for f in logs],
                "final_error_m": [f.final_error for f in logs],
                "no_final_error": int(np.sum(~np.isfinite(e))),
                "median_m": med,
                "median_ci95_m": [lo, hi],
                "trigger_s": [f.trigger_t for f in logs],
                "injected_s": [f.injected_t for f in logs],
                "ring_fired_s": [f.ring_fired_t for f in logs],
                "replans": [f.replan_stats() for f in logs],
                "predictions": [f.predictions() for f in logs],
                "loop": [f.loop_stats() for f in logs],
                "aborted": [f.aborted for f in logs],
                "planner_fault": [f.planner_fault for f in logs],
                "loop_rate_hz": [f.loop_stats().get("rate_hz") for f in logs],
            }
        summary["conditions"] = conditions
        summary["paired_vs_uncompensated"] = self._paired()
        if self.figures is not None:
            summary["figures"] = [str(p) for p in self.figures]
        return summary


def _trial_line(c: str, i: int, seed: int, log, path: Path) -> str:
    rs, ls = log.replan_stats(), log.loop_stats()
    extra = f", loop {ls['rate_hz']:.0f} Hz ± {ls['jitter_ms_std']:.1f} ms" if ls else ""
    trig = f"{log.trigger_t:.3f} s" if log.trigger_t is not None else "-"
    if log.relay_failsafe_reports():  # the transmitter held neutral, not our commands
        extra += f", relay failsafe in {log.relay_failsafe_reports()} reports"
    acc = [r for r in log.replans if r.accepted]
    pred = (
        f"; last plan J {acc[-1].cost:.3f}, predicted {100 * acc[-1].predicted_error:.1f} cm"
        if acc
        else ""
    )
    return (
        f"{c:>13} trial {i:2d} (seed {seed}): final error "
        f"{100 * log.final_error:6.1f} cm{pred}; trigger {trig}; replans "
        f"{rs['answered']}/{rs['requested']}, late {rs['late']}{extra}; log {path}"
    )


def fly(
    mission: str = "perch.yaml",
    *,
    condition: str = "mission",
    trials: int = 1,
    seed: int = 0,
    fast: bool = False,
    plan_file: Path | None = None,
    out: Path | None = None,
    threads: int | None = None,
    workers: int | None = None,
    ray_address: str | None = None,
    echo: Callable[[str], None] = _echo_nothing,
    note: Callable[[str], None] = _echo_nothing,
    progress: Callable[[int, int], None] | None = None,
) -> FlyReport:
    """Fly the perch with the real-time NMPC, `trials` times per condition ("all": each of
    flight.CONDITIONS). Each trial's line goes to `echo`, progress notes (planning, armed)
    to `note`, `progress(done, total)` after each lock-step trial. A flight interrupted
    before launch is a CommandError; one interrupted, failed (`FlightLog.fatal`, e.g. its
    planner) or aborted on hardware in the air ends the run and is the report's `failure`.
    `workers` / `ray_address` (`fast` only): the trials fly on Ray (`campaign`), the same
    flights as the serial run's, logged to the same files."""
    distributed = workers is not None or ray_address is not None
    if distributed and not fast:
        raise CommandError("--workers and --ray-address are for --fast (lock-step) flights only")
    if distributed:
        from .campaign import CampaignError, import_ray

        try:
            import_ray()
        except CampaignError as err:
            raise CommandError(err.message, err.code) from None
    m = load(mission, {})
    # Everything a user can get wrong, before Taichi starts or anything is flown.
    out_dir = out or LOG_DIR / f"fly-{run_stamp()}"
    check_output("--out", out_dir, folder=True)
    earlier = sorted(out_dir.glob("*.rrd")) if out_dir.is_dir() else []
    if earlier:  # they would be overwritten, or mixed with this run's
        raise CommandError(
            f"--out {out_dir}: holds earlier flight logs ({earlier[0].name}); give a new folder"
        )
    x0 = m.simulation.initial_state
    box = m.controller.safety_box
    if not (box[0] <= x0[0] <= box[1] and box[2] <= x0[1] <= box[3]):
        raise CommandError(
            f"mission {mission}: controller.safety_box {list(box)} does not hold the launch "
            f"point (x, z) = ({x0[0]:g}, {x0[1]:g}) m: every flight would abort at launch"
        )
    plan0 = None
    if plan_file is not None:
        plan0 = load_plan(plan_file)
        dt, steps = m.simulation.dt, m.planner.horizon_steps
        if abs(plan0.dt - dt) > 1e-12 or len(plan0.u_nominal) != steps:
            raise CommandError(
                f"--plan {plan_file}: made with dt = {plan0.dt:g} s over "
                f"{len(plan0.u_nominal)} steps; mission {mission} flies dt = {dt:g} s over {steps}"
            )
        if plan0.A is None and m.controller.link_latency_s > 0.5 * dt + 1e-12:  # d > 0
            # without them the delay predictor would coast on kinematics alone (no gravity,
            # no lift): 15 rad/s of median command error on a perch's nominal
            raise CommandError(
                f"--plan {plan_file}: has no fitted model (A, B), which the link latency's "
                "delay predictor needs: make it again with vpm plan"
            )
    if m.backend == "hardware" and (trials > 1 or condition in ("all", "oracle")):
        raise CommandError("--trials and --condition all/oracle are for backend: sim")
    if m.backend == "hardware" and distributed:
        raise CommandError("--workers and --ray-address are for backend: sim")
    if m.backend == "hardware" and fast:  # its replans would run inside the control loop
        raise CommandError("--fast (lock-step) flights are for backend: sim")
    from . import runtime

    # Lock-step: the replans run here (all cores by default); real time: in the planner
    # process (one thread by default), the control loop on one.
    runtime.init("cpu", "f32", threads if fast else 1)
    from . import figures, flight, perching, recording, scenarios
    from .controller import plan_is_finite
    from .hardware import HardwareError

    conds = (
        [*flight.CONDITIONS, flight.ORACLE]  # the paper's three, and the SITL diagnostic
        if condition == "all"
        else [m.condition if condition == "mission" else condition]
    )
    if any(c != "undisturbed" for c in conds) and m.disturbance is None:
        raise CommandError(f"condition {conds[-1]}: mission {mission} has no disturbance section")
    sim = scenarios.simulator_for(m)
    # The cluster is joined before planning: a wrong --ray-address costs no planning time.
    pool = _open_pool(workers, ray_address) if distributed else None
    try:
        hw: dict = {}
        if plan0 is None:  # before the hardware: a refusal then leaves nothing open
            check_planner_memory(m, m.planner.offline_iterations)
        try:
            if m.backend == "hardware":  # before planning: a missing port costs seconds
                note("checking the relay and the motion capture ...")
                try:
                    hw["link"], hw["mocap"] = flight.connect_hardware(m)
                except HardwareError as err:
                    raise CommandError(f"cannot start the flight: {err}", 1) from None
            if plan0 is None:
                note("planning the perch before launch ...")
                plan0 = flight.offline_plan(m, perching.PerchPlanner(sim, m.perch_settings()))
                if not plan_is_finite(plan0):
                    raise CommandError(
                        f"mission {mission}: the pre-launch plan is not finite (its rollouts "
                        "diverge): check the glider and simulation sections"
                    )
        except BaseException as err:  # a refused plan too: the relay to neutral, mocap closed
            closed = [part.close() for part in hw.values()]
            if isinstance(err, KeyboardInterrupt | flight.FlightInterrupted):
                err = _interrupted(err, " before launch: nothing was flown")
            if isinstance(err, CommandError):
                err.stuck_reader = "mocap" in hw and not closed[-1]
                raise err from None
            raise

        def record(c: str, i: int, log) -> None:
            path = out_dir / f"{c}-{i:02d}.rrd"
            with flight.signals_deferred() as held:  # an interrupt waits for the file
                try:
                    rec = recording.open_recording(path, blueprint=recording.flight_blueprint())
                    recording.log_flight(rec, log, sim.glider_params, sim.layout)
                    recording.close_recording(rec)
                except (OSError, RuntimeError) as err:
                    why = getattr(err, "strerror", None) or err
                    raise CommandError(f"--out {out_dir}: cannot write ({why})", 1) from None
            echo(_trial_line(c, i, seed + i, log, path))
            if held and not log.interrupted:  # between flights: the run ends, this one kept
                name = "Ctrl-C" if held[0] == "SIGINT" else held[0]
                raise CommandError(
                    f"interrupted ({name}) after {c} trial {i}: its log {path} is written",
                    130 if held[0] == "SIGINT" else 1,
                )

        results: dict[str, list] = {c: [] for c in conds}
        failure = None
        if distributed:
            flown = _fly_distributed(pool, m, plan0, conds, trials, seed, record, progress)
        for c in conds:
            for i in range(trials):
                if distributed:
                    log = flown[c, i]
                else:
                    log = flight.fly(
                        m,
                        condition=c,
                        seed=seed + i,
                        fast=fast,
                        plan=plan0,
                        threads=threads or 1,
                        link=hw.get("link"),
                        mocap=hw.get("mocap"),
                        on_armed=note,
                    )
                    record(c, i, log)
                    if progress is not None and fast:
                        progress(conds.index(c) * trials + i + 1, len(conds) * trials)
                results[c].append(log)
                if log.fatal or (log.aborted and m.backend == "hardware"):
                    failure = log
                    break
                if log.aborted:
                    echo(f"{'':>13} trial {i:2d} aborted: {log.aborted}")
            if failure:
                break
    finally:
        if pool is not None:
            pool.close()
    figs = None
    if not failure:
        target = np.asarray(m.planner.target_state)
        figs = figures.experiment_figures(results, target, out_dir, "summary")
    return FlyReport(mission, fast, trials, results, out_dir, figs, failure)


def _open_pool(workers: int | None, address: str | None):
    """campaign.RayPool(workers, address), or its failure as a CommandError."""
    from .campaign import CampaignError, RayPool

    try:
        return RayPool(workers, address)
    except CampaignError as err:
        raise CommandError(err.message, err.code) from None


def _fly_distributed(
    pool, m, plan0, conds: list[str], trials: int, seed: int, record, progress
) -> dict[tuple[str, int], Any]:
    """Every (condition, trial) flown on the Ray `pool`; each recorded (log file, trial line)
    as it comes back. {(condition, i): flight.FlightLog}; a lost trial is a CommandError."""
    from . import flight
    from .campaign import CampaignError, fly_trial

    items = [(c, seed + i) for c in conds for i in range(trials)]
    flown: dict[tuple[str, int], Any] = {}
    try:
        for k, (j, log) in enumerate(
            pool.map(
                fly_trial,
                (m, plan0),
                items,
                describe=lambda it: f"trial {it[0]} seed {it[1]}",
            ),
            1,
        ):
            c, s = items[j]
            flown[c, s - seed] = log
            record(c, s - seed, log)
            if progress is not None:
                progress(k, len(items))
    except CampaignError as err:
        raise CommandError(
            f"{err.message} ({len(flown)} of {len(items)} flown)", err.code
        ) from None
    except (KeyboardInterrupt, flight.FlightInterrupted) as err:
        raise _interrupted(err, f": {len(flown)} of {len(items)} trials flown and logged") from None
    return flown


# --- tune -----------------------------------------------------------------------------------


@dataclass
class TuneReport:
    """`vpm tune`: every configuration's rung and errors, the best, its held-apart check."""

    mission: str
    condition: str
    seeds: list[int]
    holdout_seeds: list[int]
    trials: list  # campaign.TuneTrial, index 0 the mission as given
    best: Any
    out_dir: Path
    best_mission: Path
    table: Path

    @property
    def at_least_as_good(self) -> bool | None:
        """The best's held-apart median is no worse than the given mission's (None: no
        held-apart seeds flown, or the mission itself won and there is nothing to check)."""
        b, s = self.best.holdout_median, self.trials[0].holdout_median
        if self.best.index == 0 or b is None or s is None:
            return None
        return bool(b <= s)

    def holdout_paired(self) -> tuple[int, int, float, float, float] | None:
        """(better on k of n held-apart seeds, median Δ best − mission [m] and its
        `stats.median_ci`), over the seeds both flew to a final error; None without them."""
        from .stats import paired_by_seed, paired_difference_ci, paired_wins

        if self.best.index == 0 or not self.best.holdout or not self.trials[0].holdout:
            return None
        b, s = paired_by_seed(
            dict(zip(self.holdout_seeds, self.best.holdout, strict=True)),
            dict(zip(self.holdout_seeds, self.trials[0].holdout, strict=True)),
        )
        if not b.size:
            return None
        return (*paired_wins(b, s), *paired_difference_ci(b, s))

    def summary(self) -> str:
        lines = [
            f"tuned {len(self.trials)} configurations of {self.mission} ({self.condition}) on "
            f"seeds {self.seeds[0]}..{self.seeds[-1]} by successive halving:",
            "config  rung  seeds  median [cm]  held-apart median [cm]  overrides",
        ]
        for t in sorted(self.trials, key=lambda t: (-t.rung, t.median, t.index)):
            r = t.row()
            hold = f"{100 * r['holdout_median_m']:10.1f}" if r["holdout_median_m"] else " " * 10
            name = ", ".join(f"{k}={v}" for k, v in t.overrides.items()) or "(the mission)"
            lines.append(
                f"{t.index:6d}  {t.rung:4d}  {len(t.errors):5d}  {100 * t.median:11.1f}  "
                f"{hold}              {name}"
            )
        verdict = self.at_least_as_good
        if self.best.index == 0:
            lines.append("the mission as given won the search: best.yaml is the mission")
        elif verdict is not None:
            b, s = self.best.holdout_median, self.trials[0].holdout_median
            paired = ""
            if (p := self.holdout_paired()) is not None:
                k, n, d, lo, hi = p
                ci = f" [{100 * lo:+.1f}, {100 * hi:+.1f}]" if math.isfinite(lo) else ""
                paired = f" (better on {k} of {n}, paired median Δ {100 * d:+.1f} cm{ci})"
            lines.append(
                f"held-apart seeds {self.holdout_seeds[0]}..{self.holdout_seeds[-1]}: best "
                f"{100 * b:.1f} cm against the mission's {100 * s:.1f} cm{paired}: "
                + ("at least as good" if verdict else "WORSE: keep the mission as it is")
            )
        lines.append(f"best mission: {self.best_mission}\ntable: {self.table}")
        return "\n".join(lines)

    def to_json(self) -> dict:
        return {
            "mission": self.mission,
            "condition": self.condition,
            "seeds": self.seeds,
            "holdout_seeds": self.holdout_seeds,
            "best": self.best.index,
            "best_mission": str(self.best_mission),
            "at_least_as_good": self.at_least_as_good,
            "holdout_paired": (
                None
                if (p := self.holdout_paired()) is None
                else dict(
                    zip(("wins", "seeds", "median_delta_m", "low_m", "high_m"), p, strict=True)
                )
            ),
            "trials": [
                {**t.row(), "errors_m": t.errors, "holdout_m": t.holdout} for t in self.trials
            ],
        }


@dataclass
class CompareReport:
    """`vpm compare`: two `vpm fly --json` runs paired by seed, per condition both flew."""

    before: Path
    after: Path
    rows: list[dict]

    def summary(self) -> str:
        lines = [
            f"{self.after} against {self.before}, paired by seed (final distance to the perch):",
            "condition       seeds  before median  after median  after better / equal  "
            "median Δ after − before [95% CI]",
        ]
        for r in self.rows:
            ci = r["delta_ci_m"]
            band = f" [{100 * ci[0]:+.1f}, {100 * ci[1]:+.1f}]" if math.isfinite(ci[0]) else ""
            lines.append(
                f"{r['condition']:14s}  {r['seeds']:5d}  {100 * r['before_median_m']:10.1f} cm"
                f"  {100 * r['after_median_m']:9.1f} cm  {r['after_better']:9d} / "
                f"{r['equal']:<9d}  {100 * r['median_delta_m']:+.1f} cm{band}"
            )
        return "\n".join(lines)

    def to_json(self) -> dict:
        return {"before": str(self.before), "after": str(self.after), "conditions": self.rows}


def _flown_errors(path: Path) -> dict[str, dict[int, float]]:
    """{condition: {seed: final error [m]}} of a `vpm fly --json` file (no final error: left
    out); a file that is not one is a CommandError."""
    try:
        data = json.loads(Path(path).read_text())
        out = {}
        for cond, c in data["conditions"].items():
            pairs = zip(c["seeds"], c["final_error_m"], strict=True)
            out[cond] = {int(s): float(e) for s, e in pairs if e is not None}
        return out
    except OSError as err:
        raise CommandError(f"{path}: cannot read ({err.strerror or err})") from None
    except (ValueError, KeyError, TypeError, AttributeError):
        raise CommandError(f"{path}: not the --json of vpm fly") from None


def compare(before: Path, after: Path) -> CompareReport:
    """Pair two `vpm fly --json` runs by seed: for each condition both flew, on the seeds
    both flew to a final error, on how many `after` is lower and the median difference with
    its `stats.median_ci`."""
    from .stats import paired_by_seed, paired_difference_ci, paired_wins

    a, b = _flown_errors(before), _flown_errors(after)
    rows = []
    for cond in [c for c in a if c in b]:
        y, x = paired_by_seed(b[cond], a[cond])
        if not x.size:
            continue
        wins, n = paired_wins(y, x)
        d, lo, hi = paired_difference_ci(y, x)
        rows.append(
            {
                "condition": cond,
                "seeds": n,
                "before_median_m": float(np.median(x)),
                "after_median_m": float(np.median(y)),
                "after_better": wins,
                "equal": int(np.sum(y == x)),
                "median_delta_m": d,
                "delta_ci_m": [lo, hi],
            }
        )
    if not rows:
        raise CommandError(f"{before} and {after} share no condition flown on the same seeds")
    return CompareReport(Path(before), Path(after), rows)


def tune(
    mission: str = "perch.yaml",
    *,
    grid: list[str],
    samples: int | None = None,
    seeds: int = 8,
    seed: int = 0,
    min_seeds: int = 2,
    eta: int = 2,
    holdout: int = 8,
    condition: str = "mission",
    out: Path | None = None,
    workers: int | None = None,
    ray_address: str | None = None,
    echo: Callable[[str], None] = _echo_nothing,
) -> TuneReport:
    """Search the grid of mission settings (`section.key=[v1, v2]`) for the lowest median
    lock-step SITL final error over seeds seed..seed+seeds−1 by successive halving
    (`campaign.successive_halving`), the mission as given always among them (grid points equal
    to it or to an earlier point are flown once); fly the best and
    the given mission on `holdout` further seeds; write the best mission (YAML) and the table
    of trials (CSV) to `out`. On Ray with `workers` / `ray_address`, else in this process."""
    import yaml

    from . import campaign, flight
    from .missions import MissionError, parse_mission

    if min_seeds > seeds:  # the first rung would fly every seed: there is nothing to halve
        raise CommandError(f"--min-seeds {min_seeds}: at most --seeds ({seeds})")
    try:
        space = campaign.parse_grid(grid)
    except ValueError as err:
        raise CommandError(str(err)) from None
    if not space:
        raise CommandError("--grid: give at least one section.key=[v1, v2, ...]")
    size = math.prod(len(v) for v in space.values())
    if samples is not None and samples > size:  # it would fly the whole grid, unasked
        raise CommandError(f"--samples {samples}: the grid has {size} points")
    m = load(mission, {})
    if m.backend != "sim":
        raise CommandError("vpm tune flies SITL: the mission needs backend: sim")
    if m.sitl.ideal and "simulation.dt" in space:  # its truth_dt was set from the mission's
        raise CommandError("--grid simulation.dt: the ideal world's truth step would not follow")
    cond = m.condition if condition == "mission" else condition
    if cond != "undisturbed" and m.disturbance is None:
        raise CommandError(f"condition {cond}: mission {mission} has no disturbance section")
    base = m.model_dump(mode="json")
    overrides = [{}] + campaign.configurations(space, samples, seed)
    missions, kept, seen = [], [], set()
    for o in overrides:
        try:
            mi = parse_mission(campaign.with_overrides(base, o), f"--grid {o}")
        except (MissionError, ValueError) as err:
            raise CommandError(str(err)) from None
        same = json.dumps(mi.model_dump(mode="json"), sort_keys=True)
        if same not in seen:  # a grid point equal to the mission (or to an earlier point)
            seen.add(same)
            missions.append(mi)
            kept.append(o)
    overrides = kept
    out_dir = out or LOG_DIR / f"tune-{run_stamp()}"
    check_output("--out", out_dir, folder=True)
    earlier = [n for n in ("best.yaml", "trials.csv") if (out_dir / n).exists()]
    if earlier:  # they would be overwritten
        raise CommandError(
            f"--out {out_dir}: holds an earlier search ({earlier[0]}); give a new folder"
        )
    if workers is None and ray_address is None:
        from . import runtime

        runtime.init("cpu", "f32", None)
    try:
        with campaign.open_pool(workers, ray_address) as pool:
            keys = [campaign.plan_key(mi) for mi in missions]
            unique = list(dict.fromkeys(keys))
            echo(f"planning {len(unique)} pre-launch plan(s) on {pool.workers} worker(s) ...")
            first = [missions[keys.index(k)] for k in unique]
            plans = dict(
                zip(unique, campaign.ordered(pool, campaign.plan_task, None, first), strict=True)
            )

            def fly_all(todo: list[tuple[int, int]]) -> dict:
                """{(config, seed): (final error, why not flown or aborted)}; a flight lost
                on a worker counts as aborted (NaN), so its configuration ranks last, and
                the search goes on unless every flight was lost."""
                items = [(missions[c], plans[keys[c]], cond, s) for c, s in todo]
                done = {}
                try:
                    for i, r in pool.map(
                        campaign.error_task,
                        None,
                        items,
                        describe=lambda it: f"config {missions.index(it[0])} seed {it[3]}",
                    ):
                        done[todo[i]] = r
                except campaign.CampaignError as err:
                    if not done:
                        raise
                    echo(f"warning: {err.message}; counted as aborted")
                return {key: done.get(key, (math.nan, "lost on its worker")) for key in todo}

            trials = [campaign.TuneTrial(i, o) for i, o in enumerate(overrides)]
            tuning = list(range(seed, seed + seeds))

            def evaluate(todo: list[tuple[int, int]]) -> dict:
                done = fly_all(todo)
                configs = sorted({c for c, _ in todo})
                echo(f"rung: {len(configs)} configuration(s), {len(todo)} flights")
                return done

            best = campaign.successive_halving(trials, tuning, evaluate, min_seeds, eta)
            held = list(range(seed + seeds, seed + seeds + holdout))
            if held and best.index != 0:  # the mission against itself would check nothing
                check = [0, best.index]
                done = fly_all([(c, s) for c in check for s in held])
                for c in check:
                    trials[c].holdout = [done[c, s][0] for s in held]
    except campaign.CampaignError as err:
        raise CommandError(err.message, err.code) from None
    except (KeyboardInterrupt, flight.FlightInterrupted) as err:  # a flight's log said so
        raise _interrupted(err, " during the search: nothing written") from None
    best_data = campaign.with_overrides(base, best.overrides)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        best_path, table = out_dir / "best.yaml", out_dir / "trials.csv"
        header = (
            f"# vpm tune of {mission} ({cond}, seeds {seed}..{seed + seeds - 1}): config "
            f"{best.index}, median final error {100 * best.median:.1f} cm\n"
        )
        best_path.write_text(header + yaml.safe_dump(best_data, sort_keys=False))
        rows = [t.row() for t in trials]
        cols = ["config", "rung", "seeds", "median_m", "mean_m", "aborted", "holdout_median_m"]
        text = ",".join(cols + ["overrides"]) + "\n"
        for r in rows:
            text += (
                ",".join(str(r[k]) for k in cols)
                + ',"'
                + json.dumps(r["overrides"]).replace('"', '""')
                + '"\n'
            )
        table.write_text(text)
    except OSError as err:
        raise CommandError(f"--out {out_dir}: cannot write ({err.strerror or err})", 1) from None
    return TuneReport(mission, cond, tuning, held, trials, best, out_dir, best_path, table)


# --- validate -------------------------------------------------------------------------------


def _verdict(row) -> str:
    """yes / NO for a checked case; a reported target says whether it is met."""
    if row.gate:
        return "yes" if row.ok else "NO"
    return "target met" if row.ok else "target not met"


@dataclass
class TheoryReport:
    """`vpm validate theory`: the table of cases, its figures and log."""

    report: Any  # validation.TheoryReport
    figures: list[Path]
    log: Path

    @property
    def failed(self) -> list:
        """The checked cases outside tolerance."""
        return [r for r in self.report.rows if r.gate and not r.ok]

    def summary(self) -> str:
        rows = self.report.rows
        lines = [
            f"{'case':44} {'quantity':42} {'model':>10} {'reference':>10} {'error':>10} "
            f"{'tolerance':>9}  pass"
        ]
        for r in rows:
            lines.append(
                f"{r.case:44} {r.quantity:42} {r.model:10.4g} {r.reference:10.4g} "
                f"{r.error:+10.3g} {r.tolerance:9.3g}  {_verdict(r)}"
            )
        lines.append(
            f"figures: {', '.join(map(str, self.figures))}\nlog: {rerun_command(self.log)}"
        )
        open_ = [r for r in rows if not r.gate and not r.ok]
        if open_:
            lines.append(f"{len(open_)} reported target(s) not met yet (README: validation)")
        if not self.failed:
            lines.append(f"all {sum(r.gate for r in rows)} checked cases within tolerance")
        return "\n".join(lines)

    def to_json(self) -> list[dict]:
        """The rows (the --json file is a list, one object per case)."""
        return [asdict(r) for r in self.report.rows]


def validate_theory(out: Path | None = None, dt_ladder: bool = False) -> TheoryReport:
    """Wagner, steady thin airfoil, Theodorsen plunge/pitch, vortex pair, Kelvin, convergence;
    with `dt_ladder` the open-loop perch's Δt ladder too (`validation.dt_ladder`)."""
    check_output("--out", out, folder=True)
    from . import runtime

    runtime.init("cpu", "f64")
    from . import figures, recording, validation

    rep = validation.run_theory(ladder=dt_ladder)
    out_dir = out or LOG_DIR / f"validate-{run_stamp()}"
    try:
        figs = figures.theory_figures(rep, out_dir, "theory")
        rec = recording.open_recording(out_dir / "theory.rrd")
    except OSError as err:
        raise _cannot_write("--out", out_dir, err) from None
    recording.log_theory(rec, rep)
    recording.close_recording(rec)
    return TheoryReport(rep, figs, out_dir / "theory.rrd")


@dataclass
class FlightCheckReport:
    """`vpm validate flight`: measured body-z acceleration against the VPM and flat plate."""

    comparisons: list  # flightcheck.Comparison, one per flight
    pooled: dict
    figure: Path
    log: Path

    def summary(self) -> str:
        from .flightcheck import PAPER

        lines = [
            f"{'model':12} {'mean':>8} {'std':>8}   paper mean   paper std   [m/s²], n samples"
        ]
        for name, st in self.pooled.items():
            lines.append(
                f"{name:12} {st['mean']:+8.2f} {st['std']:8.2f}   {PAPER[name]['mean']:+10.1f} "
                f"{PAPER[name]['std']:11.1f}   n = {st['n']}"
            )
        lines.append(f"figure: {self.figure}\nlog: {rerun_command(self.log)}")
        return "\n".join(lines)

    def to_json(self) -> dict:
        from .flightcheck import PAPER

        per = {c.source: c.stats() for c in self.comparisons}
        return {"pooled": self.pooled, "per_flight": per, "paper": PAPER}


def validate_flight(
    logs: list[Path],
    mission: str = "perch.yaml",
    *,
    dt: float | None = None,
    window: int = 15,
    out: Path | None = None,
) -> FlightCheckReport:
    """Body-z acceleration: measured against the VPM and the flat plate (paper §V-C)."""
    check_output("--out", out, folder=True)
    seen: dict[Path, Path] = {}
    for p in logs:  # one flight twice would count twice in the pooled statistics
        if p.resolve() in seen:
            raise CommandError(f"{p}: given twice (as {seen[p.resolve()]} before)")
        seen[p.resolve()] = p
    m = load(mission, {} if dt is None else {"simulation.dt": dt})
    from . import flightcheck as fc

    trajs = []
    for p in logs:
        try:
            if p.suffix.lower() == ".csv":
                trajs.append(fc.read_csv(p, m.glider.params()))
            else:
                trajs.append(fc.read_recording(p, m.controller.mocap_latency_s))
        except fc.FlightDataError as err:
            raise CommandError(str(err)) from None
    from . import runtime

    runtime.init("cpu", "f64")
    from . import figures, recording

    try:
        comps = [
            fc.replay(t, m.glider.params(), m.model.params(), m.simulation.dt, window)
            for t in trajs
        ]
    except fc.FlightDataError as err:
        raise CommandError(str(err)) from None
    pooled = fc.Comparison(
        "all",
        np.concatenate([c.t for c in comps]),
        np.concatenate([c.measured for c in comps]),
        np.concatenate([c.vpm for c in comps]),
        np.concatenate([c.flat_plate for c in comps]),
    ).stats()
    if not all(math.isfinite(v) for st in pooled.values() for v in (st["mean"], st["std"])):
        raise CommandError(
            "the replay's statistics are not finite: the flight data are not a glider's"
        )
    out_dir = out or LOG_DIR / f"validate-{run_stamp()}"
    try:
        fig = figures.acceleration_error_figure(comps, out_dir / "flight-acceleration-errors.png")
        rec = recording.open_recording(out_dir / "flight.rrd")
    except OSError as err:
        raise _cannot_write("--out", out_dir, err) from None
    recording.log_flight_check(rec, comps)
    recording.close_recording(rec)
    return FlightCheckReport(comps, pooled, fig, out_dir / "flight.rrd")


# --- missions -------------------------------------------------------------------------------


@dataclass
class ShippedMissions:
    """`vpm missions`: the missions shipped with the package."""

    paths: list[Path]

    def summary(self) -> str:
        return "\n".join(p.name for p in self.paths)

    def to_json(self) -> dict:
        return {"missions": [p.name for p in self.paths]}


def list_missions() -> ShippedMissions:
    from .missions import shipped_missions

    return ShippedMissions(list(shipped_missions()))


@dataclass
class ShippedMission:
    """`vpm missions show NAME`: one shipped mission's YAML."""

    path: Path
    text: str

    def summary(self) -> str:
        return self.text

    def to_json(self) -> dict:
        return {"name": self.path.name, "yaml": self.text}


def show_mission(name: str) -> ShippedMission:
    """A shipped mission by file name, with or without `.yaml`."""
    from .missions import shipped_missions

    found = {p.name: p for p in shipped_missions()}
    p = found.get(name) or found.get(f"{name}.yaml")
    if p is None:
        raise CommandError(f"mission {name}: not shipped (shipped: {', '.join(found)})")
    return ShippedMission(p, p.read_text(encoding="utf-8"))
