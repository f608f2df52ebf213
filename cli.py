"""`vpm`: the command line of the perching glider's vortex-particle planner and controller.

Each command parses its options, calls its function in vpm_taichi.commands and prints the
result; a CommandError becomes one line on stderr and its exit code."""

from __future__ import annotations

import math
import os
import signal
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from enum import Enum
from pathlib import Path
from typing import Annotated, Any

import typer
import typer.core

from vpm_taichi import commands
from vpm_taichi.commands import CommandError

#: The click Typer runs on (typer 0.29 carries its own copy; its exceptions are that copy's).
_click = getattr(typer.core, "_click", None) or __import__("click")


class _OneLineErrors(typer.core.TyperGroup):
    """Click's usage errors in one line, as every other error of vpm: `error: Invalid value
    for '--trials': … (vpm fly --help)`, exit 2 (click prints usage, a hint, a blank line and
    the error). A bare `vpm` still prints the help."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except _click.exceptions.NoArgsIsHelpError as err:
            err.show()
            sys.exit(err.exit_code)
        except _click.exceptions.UsageError as err:
            where = f" ({err.ctx.command_path} --help)" if err.ctx is not None else ""
            _click.echo(f"error: {err.format_message()}{where}", err=True)
            sys.exit(err.exit_code)
        except _click.exceptions.ClickException as err:
            err.show()
            sys.exit(err.exit_code)
        except typer.Abort:  # EOF at a prompt (typer 0.29's click copy has no Abort of its own)
            _click.echo("error: aborted", err=True)
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) else 0)


app = typer.Typer(
    cls=_OneLineErrors,
    help="CFD-in-the-loop perching: a batched vortex particle model of a glider.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help texts carry units such as [s] and [m/s], not markup
)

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


class PairChoice(str, Enum):
    fast = "fast"
    exact = "exact"


class PrecisionChoice(str, Enum):
    f32 = "f32"
    f64 = "f64"


class ConditionChoice(str, Enum):
    mission = "mission"
    undisturbed = "undisturbed"
    uncompensated = "uncompensated"
    compensated = "compensated"
    oracle = "oracle"
    all = "all"


#: Taichi's CPU backend starts this many threads at most (65 536 hung it past a minute).
MAX_THREADS = 256


def fail(message: str, code: int = 2) -> None:
    """A user's error: one line on stderr and a non-zero exit, no traceback."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def _hard_exit(code: int) -> None:
    """Exit without the interpreter's teardown: a mocap SDK thread stuck in C++ would abort
    it (exit 134)."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _call(command: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """The command's result; its CommandError is a one-line error and its exit code."""
    from vpm_taichi.runtime import ArchUnavailable

    try:
        return command(*args, **kwargs)
    except CommandError as err:
        if err.stuck_reader:
            typer.echo(f"error: {err.message}", err=True)
            _hard_exit(err.code)
        fail(err.message, err.code)
    except ArchUnavailable as err:
        fail(str(err), 2)
    except KeyboardInterrupt:  # typer would exit 130 without a word
        fail("interrupted (Ctrl-C)", 130)


def _finite_json(value: object) -> object:
    """NaN and ±inf as null: `json.dumps` would write NaN, which is not JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_json(v) for v in value]
    return value


def write_json(path: Path, payload: object) -> None:
    """Write a --json result; a path that cannot be written is a one-line error."""
    import json

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(_finite_json(payload), indent=2, allow_nan=False))
    except OSError as err:
        fail(f"--json {path}: cannot write ({err.strerror or err})", 1)


def check_json(
    path: Path | None,
    outputs: dict[str, Path | None] | None = None,
    inputs: dict[str, Path | str | None] | None = None,
    folders: dict[str, Path | None] | None = None,
) -> None:
    """A --json path that cannot be written is refused before any work is done, and so are
    outputs that would overwrite each other or an input (`commands.check_paths`)."""
    _call(commands.check_output, "--json", path)
    _call(commands.check_paths, {"--json": path, **(outputs or {})}, inputs, folders)


@contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """SIGTERM ends a flight (or a search) as Ctrl-C does (neutral, log, summary), exit 1."""
    from vpm_taichi.flight import FlightInterrupted

    def _terminate(signum, frame):
        raise FlightInterrupted("SIGTERM")

    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _stderr(line: str) -> None:
    typer.echo(line, err=True)


@contextmanager
def _progressbar(label: str) -> Iterator[Callable[[int, int], None]]:
    """A `progress(k, n)` drawing a bar on stderr, opened at the first step."""
    bar, done = None, 0

    def update(k: int, n: int) -> None:
        nonlocal bar, done
        if bar is None:
            bar = typer.progressbar(length=n, label=label, file=sys.stderr).__enter__()
        bar.update(k - done)
        done = k

    try:
        yield update
    finally:
        if bar is not None:
            bar.__exit__(None, None, None)


@contextmanager
def _campaign_progress(label: str) -> Iterator[Callable[[int, int], None]]:
    """A `progress(done, total)` for campaigns: a rich bar on stderr while it is a terminal
    (trial lines printed meanwhile go above it), nothing otherwise."""
    from rich.console import Console

    console = Console(file=sys.stderr)
    if not console.is_terminal:
        yield lambda k, n: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    with Progress(
        f"[bold]{label}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        redirect_stdout=True,
    ) as bar:
        task = None

        def update(k: int, n: int) -> None:
            nonlocal task
            if task is None:
                task = bar.add_task(label, total=n)
            bar.update(task, completed=k, total=n)

        yield update


WorkersOption = Annotated[
    int | None,
    typer.Option(
        min=1,
        max=4096,
        help="Run the trials (fly: --fast only; plan: the --sweep) on a local Ray with this "
        "many workers (the `cluster` extra). With --ray-address: that many on the cluster.",
    ),
]
RayAddressOption = Annotated[
    str | None,
    typer.Option(help="Join this Ray cluster (e.g. ray://head:10001 or auto) instead."),
]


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
        float | None,
        typer.Option(help="Prescribed motion: speed [m/s] (default: the initial |v|)."),
    ] = None,
    alpha_deg: Annotated[
        float | None, typer.Option(help="Impulsive start: angle of attack [deg] (default 5).")
    ] = None,
    pitch_rate_deg: Annotated[
        float | None, typer.Option(help="Pitch ramp: rate [deg/s] (default 200).")
    ] = None,
    pitch_max_deg: Annotated[
        float | None, typer.Option(help="Pitch ramp: final pitch [deg] (default 60).")
    ] = None,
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
    check_json(json_path, {"--out": out}, {"mission": mission, "--plan file": plan_file})
    with _progressbar("simulating") as progress:
        result = _call(
            commands.simulate,
            mission,
            motion=motion.value,
            steps=steps,
            dt=dt,
            speed=speed,
            alpha_deg=alpha_deg,
            pitch_rate_deg=pitch_rate_deg,
            pitch_max_deg=pitch_max_deg,
            disturbance=disturbance,
            plan_file=plan_file,
            out=out,
            arch=arch.value,
            precision=precision.value if precision else None,
            progress=progress,
        )
    if result.diverged:
        typer.echo("warning: the state diverged (non-finite values); see the log", err=True)
    typer.echo(result.summary())
    if json_path is not None:
        write_json(json_path, result.to_json())


@app.command()
def bench(
    mission: Annotated[str, typer.Option("--mission", "-m", help="Mission YAML.")] = "perch.yaml",
    arch: Annotated[ArchChoice, typer.Option(help="Taichi backend.")] = ArchChoice.cpu,
    threads: Annotated[
        int | None, typer.Option(min=1, max=MAX_THREADS, help="CPU threads (default: all cores).")
    ] = None,
    steps: Annotated[int, typer.Option(min=1, max=10000, help="Steps per rollout.")] = 80,
    repeats: Annotated[int, typer.Option(min=1, max=100, help="Timed runs per row.")] = 7,
    batches: Annotated[
        str, typer.Option(help="Comma-separated batch sizes (default: the paper's table).")
    ] = "1,128,256,512,1024",
    pair_kernel: Annotated[
        PairChoice | None,
        typer.Option(help="Free-vortex pair in f32 (default: the mission's model.pair_kernel)."),
    ] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="Write the results.")] = None,
) -> None:
    """Time batched f32 rollouts against the paper's table and the NumPy reference."""
    check_json(json_path, inputs={"mission": mission})
    result = _call(
        commands.bench,
        mission,
        arch=arch.value,
        threads=threads,
        steps=steps,
        repeats=repeats,
        batches=batches,
        pair_kernel=None if pair_kernel is None else pair_kernel.value,
        echo=typer.echo,
    )
    typer.echo(result.summary())
    if json_path is not None:
        write_json(json_path, result.to_json())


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
    sweep: Annotated[
        bool, typer.Option(help="Initial-condition sweep of the plan's policies (ẋ by default).")
    ] = False,
    sweep_points: Annotated[
        int | None, typer.Option(min=2, max=1001, help="Points per sweep (default 21).")
    ] = None,
    sweep_state: Annotated[
        list[str] | None,
        typer.Option(
            help="The state slice to sweep: xdot, zdot, theta or z (repeat for several; "
            "implies --sweep). Default: xdot."
        ),
    ] = None,
    sweep_range: Annotated[
        list[str] | None,
        typer.Option(
            metavar="LO,HI",
            help="The range of each --sweep-state, in order, as LO,HI (e.g. -0.5,0.5; "
            "default: ẋ [6, 8] m/s; ż, θ, z the nominal's initial value ± 1 m/s, ± 0.1 rad, "
            "± 0.1 m).",
        ),
    ] = None,
    figure: Annotated[Path | None, typer.Option(help="Sweep figure (.png).")] = None,
    arch: Annotated[ArchChoice, typer.Option(help="Taichi backend.")] = ArchChoice.cpu,
    threads: Annotated[
        int | None, typer.Option(min=1, max=MAX_THREADS, help="CPU threads.")
    ] = None,
    ring_bound: Annotated[
        bool,
        typer.Option(
            help="The offline bound: ring-blind vs ring-aware plans (1024 x 30, or "
            "--iterations) flown in the SITL truth with the mission's ring; no plan is saved."
        ),
    ] = False,
    workers: WorkersOption = None,
    ray_address: RayAddressOption = None,
) -> None:
    """Plan the perch (MPPI over VPM rollouts) and its least-squares TVLQR policy."""
    check_json(json_path, {"--out": out, "--log": log, "--figure": figure}, {"mission": mission})
    sweeping = sweep or bool(sweep_state) or bool(sweep_range)
    if ring_bound:
        ignored = [
            option
            for option, given in (
                ("--out", out is not None),
                ("--log", log is not None),
                ("--sweep", sweeping),
                ("--sweep-points", sweep_points is not None),
                ("--figure", figure is not None),
                ("--arch", arch != ArchChoice.cpu),
                ("--workers", workers is not None),
                ("--ray-address", ray_address is not None),
            )
            if given
        ]
        if ignored:
            fail(f"--ring-bound saves no plan and sweeps nothing: {ignored[0]} does not apply")
        bound = _call(commands.ring_bound, mission, iterations=iterations or 30, threads=threads)
        typer.echo(bound.summary())
        if json_path is not None:
            write_json(json_path, bound.to_json())
        return
    result = _call(
        commands.plan,
        mission,
        iterations=iterations,
        out=out,
        log=log,
        sweep=sweeping,
        sweep_points=sweep_points,
        figure=figure,
        arch=arch.value,
        threads=threads,
        workers=workers,
        ray_address=ray_address,
        sweep_states=sweep_state or ("xdot",),
        sweep_ranges=sweep_range,
    )
    typer.echo(result.summary())
    if json_path is not None:
        write_json(json_path, result.to_json())


@app.command()
def fly(
    mission: Annotated[str, typer.Option("--mission", "-m", help="Mission YAML.")] = "perch.yaml",
    condition: Annotated[
        ConditionChoice,
        typer.Option(
            help="Experiment condition (default: the mission's); oracle: SITL only, the true "
            "ring enters the controller's model when fired; all: the paper's three and the "
            "oracle, paired by seed."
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
    threads: Annotated[
        int | None,
        typer.Option(
            min=1,
            max=MAX_THREADS,
            help="CPU threads of the planner (default: 1 in real time, all cores with --fast).",
        ),
    ] = None,
    workers: WorkersOption = None,
    ray_address: RayAddressOption = None,
) -> None:
    """Fly the perch with the real-time NMPC: the simulated glider, or the real one."""
    check_json(
        json_path, inputs={"mission": mission, "--plan file": plan_file}, folders={"--out": out}
    )
    if (workers is not None or ray_address is not None) and not fast:
        fail(
            "--workers and --ray-address are for --fast (lock-step) flights: "
            "real time is never distributed"
        )
    if characterize:
        ignored = [
            name
            for name, given in (
                ("--plan", plan_file is not None),
                ("--out", out is not None),
                ("--condition", condition.value != "mission"),
                ("--workers", workers is not None),
                ("--ray-address", ray_address is not None),
                ("--threads", threads is not None),
            )
            if given
        ]
        if ignored:
            fail(f"--characterize fires the ring alone: {ignored[0]} does not apply to it")
        ch = _call(commands.characterize, mission, trials=trials, seed=seed, fast=fast)
        typer.echo(ch.summary())
        if json_path is not None:
            write_json(json_path, ch.to_json())
        return
    with _sigterm_interrupts():
        with _campaign_progress("flying") as progress:
            result = _call(
                commands.fly,
                mission,
                condition=condition.value,
                trials=trials,
                seed=seed,
                fast=fast,
                plan_file=plan_file,
                out=out,
                threads=threads,
                workers=workers,
                ray_address=ray_address,
                echo=typer.echo,
                note=_stderr,
                progress=progress if fast else None,
            )
    typer.echo(result.summary())
    if json_path is not None:
        write_json(json_path, result.to_json())
    if result.failure:
        typer.echo(f"error: {result.failure.failure_reason}", err=True)
        if result.failure.hardware_reader:
            _hard_exit(result.exit_code)
        raise typer.Exit(result.exit_code)


@app.command()
def tune(
    mission: Annotated[str, typer.Option("--mission", "-m", help="Mission YAML.")] = "perch.yaml",
    grid: Annotated[
        list[str] | None,
        typer.Option(
            help="A setting and its values, section.key=[v1, v2, ...] (YAML); repeat it. "
            "Default: planner.noise_std=[2, 3, 4] and planner.temperature=[0.02, 0.05].",
        ),
    ] = None,
    samples: Annotated[
        int | None, typer.Option(min=1, help="Draw this many of the grid's points at random.")
    ] = None,
    seeds: Annotated[int, typer.Option(min=1, max=1000, help="Tuning seeds.")] = 8,
    seed: Annotated[int, typer.Option(min=0, max=2**31, help="First tuning seed.")] = 0,
    min_seeds: Annotated[int, typer.Option(min=1, help="Seeds of the first rung.")] = 2,
    eta: Annotated[int, typer.Option(min=2, max=10, help="Keep 1/eta per rung.")] = 2,
    holdout: Annotated[
        int, typer.Option(min=0, max=1000, help="Held-apart seeds (after the tuning ones).")
    ] = 8,
    condition: Annotated[
        ConditionChoice, typer.Option(help="Condition flown (default: the mission's).")
    ] = ConditionChoice.mission,
    out: Annotated[Path | None, typer.Option(help="Folder for best.yaml and trials.csv.")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="Write the results.")] = None,
    workers: WorkersOption = None,
    ray_address: RayAddressOption = None,
) -> None:
    """Tune planner/policy settings for the lowest median lock-step SITL final error."""
    check_json(json_path, inputs={"mission": mission}, folders={"--out": out})
    if condition in (ConditionChoice.all,):
        fail("--condition all: vpm tune flies one condition")
    with _sigterm_interrupts():
        result = _call(
            commands.tune,
            mission,
            grid=grid or ["planner.noise_std=[2, 3, 4]", "planner.temperature=[0.02, 0.05]"],
            samples=samples,
            seeds=seeds,
            seed=seed,
            min_seeds=min_seeds,
            eta=eta,
            holdout=holdout,
            condition=condition.value,
            out=out,
            workers=workers,
            ray_address=ray_address,
            echo=_stderr,
        )
    typer.echo(result.summary())
    if json_path is not None:
        write_json(json_path, result.to_json())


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
    typer.echo(commands.list_missions().summary())


@missions_app.command("show")
def missions_show(
    name: Annotated[str, typer.Argument(help="A shipped mission, e.g. perch.yaml.")],
) -> None:
    """Print a shipped mission's YAML (copy it and edit the copy)."""
    typer.echo(_call(commands.show_mission, name).summary(), nl=False)


@app.command()
def compare(
    before: Annotated[Path, typer.Argument(help="A `vpm fly --json` file.")],
    after: Annotated[Path, typer.Argument(help="Another, flown on some of the same seeds.")],
    json_path: Annotated[Path | None, typer.Option("--json", help="Write the table.")] = None,
) -> None:
    """Two runs of `vpm fly` paired by seed: wins and the median difference per condition."""
    check_json(json_path, inputs={"before": before, "after": after})
    result = _call(commands.compare, before, after)
    typer.echo(result.summary())
    if json_path is not None:
        write_json(json_path, result.to_json())


@validate_app.command("theory")
def validate_theory(
    out: Annotated[Path | None, typer.Option(help="Folder for figures and the log.")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="Write the table.")] = None,
    dt_ladder: Annotated[
        bool,
        typer.Option(
            "--dt-ladder",
            help="Add the open-loop perch at 10 ms down to 0.156 ms against the finest (minutes).",
        ),
    ] = False,
) -> None:
    """Wagner, steady thin airfoil, Theodorsen plunge/pitch, vortex pair, Kelvin, convergence."""
    check_json(json_path, folders={"--out": out})
    result = _call(commands.validate_theory, out, dt_ladder=dt_ladder)
    typer.echo(result.summary())
    if json_path is not None:
        write_json(json_path, result.to_json())
    if result.failed:
        typer.echo(f"error: {len(result.failed)} case(s) outside tolerance", err=True)
        raise typer.Exit(1)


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
    inputs = {"mission": mission, **{f"flight log {p}": p for p in logs}}
    check_json(json_path, inputs=inputs, folders={"--out": out})
    result = _call(commands.validate_flight, logs, mission, dt=dt, window=window, out=out)
    typer.echo(result.summary())
    if json_path is not None:
        write_json(json_path, result.to_json())


if __name__ == "__main__":
    app()
