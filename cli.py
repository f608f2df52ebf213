"""`vpm`: the command line of the perching glider's vortex-particle planner and controller."""

from __future__ import annotations

import json
import math
import os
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
    from vpm_taichi.missions import MissionError, load_mission, parse_mission

    try:
        mission = load_mission(mission_path)
        if overrides:
            data = mission.model_dump()
            for dotted, value in overrides.items():
                section, key = dotted.split(".")
                data[section][key] = value
            mission = parse_mission(data, f"option --{key.replace('_', '-')}")
    except MissionError as err:
        fail(str(err))
    return mission


def _default_log(kind: str) -> Path:
    return LOG_DIR / f"{kind}-{datetime.now().strftime('%Y%m%d-%H%M%S')}.rrd"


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

    sim = scenarios.simulator_for(m)
    x0 = np.asarray(sim_cfg.initial_state, float)
    u = kin = None
    n = sim_cfg.steps
    v = speed if speed is not None else float(np.hypot(x0[4], x0[5]))
    if motion is Motion.glider:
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
            sim, x0, elevator_rate=u, kinematics=kin, disturbance=ring, progress=progress
        )
    wall = time.perf_counter() - t0
    recording.log_run(rec, result, sim.glider, sim.layout)
    recording.close_recording(rec)

    r = result.result
    final = r.traj[0, -1]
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
    typer.echo(f"log: {log_path}\nopen it with: rerun {log_path}")
    if json_path is not None:
        try:
            json_path.parent.mkdir(parents=True, exist_ok=True)
            json_path.write_text(json.dumps(summary, indent=2))
        except OSError as err:
            fail(f"--json {json_path}: cannot write ({err.strerror or err})", 1)


if __name__ == "__main__":
    app()
