"""`vpm bench`: the paper's rollout runtime table (§III-C), measured on this machine.

Each row is a full glider + VPM rollout of B instances over T steps from the mission's
initial state, with noisy pull-up elevator commands like MPPI samples (so the LEV is shed and
the wake reaches N_w,max), on a fresh copy of the initial state each repeat: nothing is cached
between repeats that a replan could not cache. The NumPy reference (`numpy_model.py`) runs the
same step on the same inputs in the same precision.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from dataclasses import dataclass, field

import numpy as np

from . import numpy_model
from .rollout import BatchState, Simulator

#: The paper's Table "Runtime vs. batch size" (RTX 5080, 80 steps, N_w,max = 60) [ms].
PAPER_MS = {1: 8.0, 128: 10.3, 256: 12.2, 512: 16.3, 1024: 27.2}


@dataclass
class BenchRow:
    batch: int
    ms_median: float
    ms_min: float
    cpu_ms_min: float  # CPU time of the process (all threads), least over the repeats
    model_steps_per_s: float
    pairs_per_s: float
    paper_ms: float | None
    numpy_ms: float | None = None

    @property
    def speedup(self) -> float | None:
        return None if self.numpy_ms is None else self.numpy_ms / self.ms_median


@dataclass
class BenchResult:
    machine: str
    arch: str
    threads: int | None
    precision: str
    settings: dict
    first_call_s: float
    rows: list[BenchRow] = field(default_factory=list)
    pair_ceiling_per_s: float | None = None
    replan: ReplanTimes | None = None


def machine_description() -> str:
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            names = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        model = names[0] if names else model
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} logical cores, {platform.system()} {platform.release()}"


def sample_inputs(
    x0: np.ndarray, base_rate: np.ndarray, batch: int, sigma: float = 2.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """B initial states and MPPI-like elevator rates around `base_rate` (T,), N(0, σ²)."""
    rng = np.random.default_rng(seed)
    u = base_rate[None, :] + rng.normal(0.0, sigma, (batch, len(base_rate)))
    return np.tile(x0, (batch, 1)), u


def pair_evaluations(shed: np.ndarray, sim: Simulator, wake0: np.ndarray) -> int:
    """Vortex-pair interactions a rollout evaluates for its live vortices.

    Per step: N_c collocation points × the wake before shedding, N_b bound vortices × the
    wake after it, and each wake vortex × (wake + N_b bound vortices)."""
    nc, nb = sim.vpm.bound_vortices + 1, sim.vpm.bound_vortices
    nw = wake0.astype(np.int64)
    total = 0
    for t in range(shed.shape[1]):
        post = nw + 1 + shed[:, t]
        total += int((nc * nw + nb * post + post * (post + nb)).sum())
        nw = np.minimum(post, sim.vpm.max_wake)
    return total


def pair_ceiling(
    batch: int = 256,
    sources: int = 64,
    steps: int = 80,
    repeats: int = 5,
    pair_kernel: str = "exact",
) -> float:
    """Pairs/s of the bare regularized gather (`bench_kernels.pair_gather_for`), median, with
    the `pair_kernel` pair where it applies (`pair_kernel.resolve`)."""
    from .bench_kernels import pair_gather_for
    from .pair_kernel import resolve
    from .rollout_kernels import CPU_TASK_PAD
    from .runtime import runtime_dtype, runtime_fp, runtime_is_cpu

    pair_gather = pair_gather_for(resolve(pair_kernel, runtime_fp()))
    rng = np.random.default_rng(0)
    vort = rng.normal(size=(batch, 4, sources)).astype(runtime_dtype())
    vort[:, 3] = 1e-8
    vel = np.zeros((batch, 2, sources), vort.dtype)
    pad = CPU_TASK_PAD if runtime_is_cpu() else 1
    pair_gather(vort, vel, 1, pad)
    ts = _time(lambda: pair_gather(vort, vel, steps, pad), repeats)
    return batch * steps * sources * sources / statistics.median(ts)


@dataclass
class ReplanTimes:
    """Median seconds of the parts of one replan cycle (paper §IV-C), B = K = 256 × 77."""

    mppi_iteration_s: float
    fit_rollouts_s: float
    fit_and_riccati_s: float


def replan_cycle(planner, base: BatchState, mean: np.ndarray, repeats: int = 5) -> ReplanTimes:
    """Time one MPPI iteration, the K perturbed rollouts of the policy fit, and the
    least-squares fit plus Riccati recursion (the paper's 9 ms "policy construction")."""
    from .policy import applied_rates, fit_least_squares

    dt = planner.sim.dt
    cost_fn = planner.costs(base, None)
    planner.mppi.iterate(mean, cost_fn)  # warm-up
    t_mppi = _time(lambda: planner.mppi.iterate(mean, cost_fn), repeats)
    nominal = planner.rollouts(base, mean[None]).traj[0]
    u_nom = applied_rates(nominal, dt)
    samples = planner.perturbed_rollouts(base, nominal, u_nom)
    t_roll = _time(lambda: planner.perturbed_rollouts(base, nominal, u_nom), repeats)
    t_policy = _time(lambda: planner.gains(fit_least_squares(nominal, samples, dt)), repeats)
    return ReplanTimes(
        statistics.median(t_mppi), statistics.median(t_roll), statistics.median(t_policy)
    )


def _time(fn, repeats: int) -> list[float]:
    return _time_both(fn, repeats)[0]


def _time_both(fn, repeats: int) -> tuple[list[float], list[float]]:
    """Wall and process CPU seconds of each repeat. On a VM whose neighbours take cores,
    the wall time wanders (±40% here) while CPU time charges only what ran."""
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return wall, cpu


def run(
    sim: Simulator,
    x0: np.ndarray,
    base_rate: np.ndarray,
    batches: list[int],
    repeats: int = 7,
    numpy_batches: tuple[int, ...] = (1, 256),
    progress=None,
) -> list[BenchRow]:
    """Time the kernel (warm) for each batch size, and the NumPy reference for some."""
    rows = []
    for b in batches:
        xb, u = sample_inputs(x0, base_rate, b)
        init: BatchState = sim.initial_state(xb)
        res = sim.rollout(init.copy(), u)  # warm-up, and the shedding pattern for the count
        pairs = pair_evaluations(res.shed, sim, init.wake_count)
        ts, cpu = _time_both(lambda: sim.rollout(init.copy(), u), repeats)  # noqa: B023
        med = statistics.median(ts)
        row = BenchRow(
            batch=b,
            ms_median=med * 1e3,
            ms_min=min(ts) * 1e3,
            cpu_ms_min=min(cpu) * 1e3,
            model_steps_per_s=b * u.shape[1] / med,
            pairs_per_s=pairs / med,
            paper_ms=PAPER_MS.get(b),
        )
        if b in numpy_batches:
            ts = _time(lambda: numpy_model.rollout(sim, init.copy(), u), 2)  # noqa: B023
            row.numpy_ms = min(ts) * 1e3
        rows.append(row)
        if progress is not None:
            progress(row)
    return rows
