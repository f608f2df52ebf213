"""The perch (paper §IV–V): MPPI over batched VPM rollouts, a least-squares TVLQR policy around
the nominal, the finite-difference baseline, and closed-loop evaluation.

Everything a plan is made from comes from rollouts of the same `Simulator` from one full model
state (glider, wake, disturbance): the current vortex state is part of the plan's input.
"""

from __future__ import annotations

import json
import math
import operator
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .glider import NX, THETA, XDOT, ZDOT, X, Z
from .model import Ring
from .mppi import MPPI, MPPIConfig, MPPIResult, terminal_cost
from .policy import LinearModel, applied_rates, finite_difference, fit_least_squares, tvlqr
from .rollout import BatchState, FeedbackLaw, RolloutResult, Simulator, concat


@dataclass(frozen=True)
class RingEvent:
    """A ring injected `step` steps after the plan's start (paper §V)."""

    step: int
    ring: Ring


@dataclass(frozen=True)
class PolicySettings:
    """Least-squares system synthesis and TVLQR (paper §IV-B); the mission's `policy:`."""

    samples: int = 256  # K perturbed rollouts
    state_std: tuple[float, ...] = (0.01, 0.01, 0.01, 0.01, 0.1, 0.1, 0.1)  # Σ_x^½
    input_std: float = 1.0  # Σ_u^½ [rad/s]
    state_weights: tuple[float, ...] = (0.1, 0.1, 5.0, 0.1, 0.1, 0.1, 5.0)  # diag Q_c
    final_weights: tuple[float, ...] = (400.0, 400.0, 10.0, 1.0, 1.0, 1.0, 1.0)  # diag Q_f,c
    input_weight: float = 0.01  # R_c
    fd_eps: tuple[float, ...] = (1e-3, 1e-3, 1e-2, 1e-2, 1e-2, 1e-2)  # θ, φ, ẋ, ż, θ̇, u


@dataclass(frozen=True)
class PerchSettings:
    """The perch problem (paper §V-A) and how it is planned; the mission's `planner:` and
    `policy:` (`missions.PlannerSection` takes its defaults from here and from `MPPIConfig`).
    The planner's random draws (MPPI and the policy's perturbations) follow `mppi.seed`."""

    target_state: tuple[float, ...] = (3.5, 0.0, math.pi / 4, 0.0, 0.5, -0.5, 0.0)  # x_d
    terminal_weights: tuple[float, ...] = (10.0, 10.0, 1.0, 0.0, 0.2, 0.2, 0.2)  # diag Q
    horizon_steps: int = 77
    offline_iterations: int = 40  # MPPI iterations of the pre-launch plan (`vpm plan`)
    mppi: MPPIConfig = MPPIConfig()
    policy: PolicySettings = PolicySettings()


@dataclass
class Plan:
    """A planned perch: nominal x̄ (N+1, 7), ū (N,) [rad/s], TVLQR gains H (N, 7), and how
    it was made. `feedback_law()` is what `vpm fly` and `vpm simulate --plan` apply."""

    dt: float
    x_nominal: np.ndarray
    u_nominal: np.ndarray
    gains: np.ndarray
    fit_residual: np.ndarray
    cost_history: list[float]
    timings: dict[str, float]
    settings: dict = field(default_factory=dict)
    mppi: MPPIResult | None = None  # not saved
    A: np.ndarray | None = None  # (N, 7, 7) the fitted A_k (the controller's delay predictor)
    B: np.ndarray | None = None  # (N, 7, 1) B_k
    delay_steps: int = 0  # d: rows 0 … d-1 are the commands already in flight (no feedback)
    warm_start: np.ndarray | None = None  # (N,) the next replan's MPPI start: the flown ū

    def feedback_law(self) -> FeedbackLaw:
        return FeedbackLaw(self.x_nominal[:-1], self.gains, self.u_nominal)

    def final_error(self, target: np.ndarray) -> dict[str, float]:
        xf = self.x_nominal[-1]
        return {
            "position_m": float(np.hypot(xf[X] - target[X], xf[Z] - target[Z])),
            "pitch_rad": float(xf[THETA] - target[THETA]),
            "final_state": xf.tolist(),
        }

    def save(self, path: Path) -> None:
        meta = {
            "dt": self.dt,
            "delay_steps": self.delay_steps,
            "cost_history": self.cost_history,
            "timings": self.timings,
            "settings": self.settings,
        }
        np.savez(
            path,
            x_nominal=self.x_nominal,
            u_nominal=self.u_nominal,
            gains=self.gains,
            fit_residual=self.fit_residual,
            meta=np.array(json.dumps(meta)),
            **({} if self.A is None else {"A": self.A, "B": self.B}),
        )

    @classmethod
    def load(cls, path: Path) -> Plan:
        with np.load(path, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"]))
            return cls(
                dt=meta["dt"],
                x_nominal=f["x_nominal"],
                u_nominal=f["u_nominal"],
                gains=f["gains"],
                fit_residual=f["fit_residual"],
                cost_history=meta["cost_history"],
                timings=meta["timings"],
                settings=meta["settings"],
                A=f["A"] if "A" in f else None,
                B=f["B"] if "B" in f else None,
                delay_steps=operator.index(meta.get("delay_steps", 0)),
            )


class PerchPlanner:
    """Plans and evaluates perches with one simulator (one Δt, glider, model, precision)."""

    def __init__(self, sim: Simulator, settings: PerchSettings) -> None:
        self.sim = sim
        self.settings = settings
        g = sim.glider_params
        self.mppi = MPPI(settings.mppi, -g.elevator_rate_max, g.elevator_rate_max)
        self.target = np.asarray(settings.target_state, float)
        self.weights = np.asarray(settings.terminal_weights, float)
        self.rng = np.random.default_rng(settings.mppi.seed)

    # -- rollouts -------------------------------------------------------------------------
    def rollouts(
        self,
        base: BatchState,
        u: np.ndarray,
        ring: RingEvent | None = None,
        glider: np.ndarray | None = None,
        feedback: FeedbackLaw | None = None,
    ) -> RolloutResult:
        """Roll out K copies of the full state `base` (batch 1) under u (K, T), optionally
        from other glider states (K, 7), injecting the ring at its step."""
        k, steps = u.shape
        state = base.tile(k)
        if glider is not None:
            state.glider[:] = glider
        cut = ring.step if ring is not None and 0 <= ring.step < steps else None
        if cut is None:
            return self.sim.rollout(state, u, feedback=feedback)
        first = self.sim.rollout(state, u[:, :cut], feedback=feedback) if cut > 0 else None
        self.sim.inject(state, ring.ring)
        fb = None if feedback is None else feedback.shifted(cut)
        second = self.sim.rollout(state, u[:, cut:], feedback=fb)
        return second if first is None else concat([first, second])

    def costs(self, base: BatchState, ring: RingEvent | None, prefix: np.ndarray | None = None):
        """J of each sampled sequence: the MPPI cost function for this start state. With a
        `prefix` (d,) — the elevator rates already commanded, acting over the first d steps
        (the link latency) — each sample is what acts after it."""

        def cost_fn(u: np.ndarray) -> np.ndarray:
            res = self.rollouts(base, with_prefix(prefix, u), ring)
            return terminal_cost(res.traj[:, -1], self.target, self.weights)

        return cost_fn

    # -- planning -------------------------------------------------------------------------
    def plan(
        self,
        base: BatchState,
        mean: np.ndarray,
        ring: RingEvent | None = None,
        iterations: int | None = None,
        prefix: np.ndarray | None = None,
    ) -> Plan:
        """MPPI from `mean` (T,), the nominal, and its LS-TVLQR policy.

        The actuation delay: `prefix` (d,) are the rates already commanded, which act over
        the first d steps whatever the plan; MPPI optimizes the T − d inputs after them and
        every rollout (MPPI, nominal, fit) applies the prefix first. The nominal is a
        trajectory that was rolled out: the last iteration's best sample, or the new MPPI
        mean ξ̂* rolled out, whichever has the lower J (the weighted mean of a rough
        landscape can be far worse than any sample it averages)."""
        t0 = time.perf_counter()
        d = 0 if prefix is None else len(prefix)
        mean = np.asarray(mean, float)
        result = self.mppi.optimize(mean[d:], self.costs(base, ring, prefix), iterations)
        t1 = time.perf_counter()
        last = result.iterations[-1]
        best = last.samples[int(np.argmin(last.costs))]
        # one rollout of both candidates: the new mean and the best evaluated sample
        cand = with_prefix(prefix, np.clip(np.stack([result.mean, best]), *self._u_limits))
        trajs = self.rollouts(base, cand, ring).traj
        j = terminal_cost(trajs[:, -1], self.target, self.weights)
        j = np.where(np.isfinite(j), j, np.inf)
        pick = 0 if j[0] <= j[1] else 1
        nominal, chosen = trajs[pick], cand[pick]
        u_nom = applied_rates(nominal, self.sim.dt)
        model, t_rollouts = self.fit(base, nominal, u_nom, ring)
        t2 = time.perf_counter()
        gains = self.gains(model)
        t3 = time.perf_counter()
        return Plan(
            dt=self.sim.dt,
            x_nominal=nominal,
            u_nominal=u_nom,
            gains=gains,
            fit_residual=model.residual,
            cost_history=result.cost_history + [float(j[pick])],
            timings={
                "mppi_s": t1 - t0,
                "fit_rollouts_s": t_rollouts,
                "fit_s": t2 - t1 - t_rollouts,
                "riccati_s": t3 - t2,
            },
            settings={
                "perch": _jsonable(asdict(self.settings)),
                "iterations": len(result.iterations),
                "nominal": "mean" if pick == 0 else "best sample",
            },
            mppi=result,
            A=model.A,
            B=model.B,
            delay_steps=d,
            warm_start=chosen,
        )

    @property
    def _u_limits(self) -> tuple[float, float]:
        return self.mppi.u_min, self.mppi.u_max

    def perturbed_rollouts(self, base, nominal, u_nom, ring=None) -> np.ndarray:
        """K trajectories (K, N+1, 7) from x̄_0 + N(0, Σ_x) under ū + N(0, Σ_u); sample 0 is
        the nominal itself."""
        s = self.settings.policy
        k = s.samples
        x0 = nominal[0] + self.rng.normal(0.0, 1.0, (k, NX)) * np.asarray(s.state_std)
        u = u_nom[None] + self.rng.normal(0.0, s.input_std, (k, len(u_nom)))
        x0[0], u[0] = nominal[0], u_nom
        return self.rollouts(base, u, ring, glider=x0).traj

    def fit(self, base, nominal, u_nom, ring=None) -> tuple[LinearModel, float]:
        """Least-squares model from K perturbed rollouts; returns it and the rollout time."""
        t0 = time.perf_counter()
        samples = self.perturbed_rollouts(base, nominal, u_nom, ring)
        t_rollouts = time.perf_counter() - t0
        return fit_least_squares(nominal, samples, self.sim.dt), t_rollouts

    def fd_model(self, base, nominal, u_nom, ring=None) -> LinearModel:
        """The finite-difference baseline: one-step central differences at each nominal step,
        each from the nominal's full model state (wake included) at that step."""
        states = []
        state = base.tile(1)
        for k in range(len(u_nom)):
            if ring is not None and ring.step == k:
                self.sim.inject(state, ring.ring)
            states.append(state.copy())
            self.sim.rollout(state, u_nom[None, k : k + 1])

        def step_fn(k, x, u):
            st = states[k].tile(len(x))
            st.glider[:] = x
            return self.sim.rollout(st, u[:, None]).traj[:, -1]

        return finite_difference(
            step_fn, nominal, u_nom, self.sim.dt, np.asarray(self.settings.policy.fd_eps)
        )

    def gains(self, model: LinearModel) -> np.ndarray:
        """TVLQR gains H_k (N, 7). The paper integrates the continuous Riccati equation, i.e.
        its Q_c and R_c weigh ∫(δxᵀQ_c δx + R_c δu²) dt: discretized, Q_c Δt and R_c Δt per
        step against the terminal Q_f,c. (Taken per step, the running θ and θ̇ terms outweigh
        Q_f,c and the policy lands further from the perch than open loop, even on the fitted
        linear model.)"""
        s, dt = self.settings.policy, self.sim.dt
        H, _ = tvlqr(
            model.A,
            model.B,
            np.diag(s.state_weights) * dt,
            np.array([[s.input_weight * dt]]),
            np.diag(s.final_weights),
        )
        return H[:, 0, :]

    # -- evaluation -----------------------------------------------------------------------
    def closed_loop(
        self,
        base: BatchState,
        x0: np.ndarray,
        law: FeedbackLaw | None,
        u_open: np.ndarray,
        ring: RingEvent | None = None,
    ) -> RolloutResult:
        """Fly K initial glider states x0 (K, 7) under a feedback law (or open loop u_open)."""
        u = np.zeros((len(x0), len(u_open))) if law is not None else np.tile(u_open, (len(x0), 1))
        return self.rollouts(base, u, ring, glider=x0, feedback=law)

    def _cost(self, traj: np.ndarray) -> float:
        return float(terminal_cost(traj[-1], self.target, self.weights))


@dataclass(frozen=True)
class SweepState:
    """One state slice `vpm plan --sweep` can sweep: its CLI name, index in the glider state,
    symbol, unit, JSON key and its default range, either `span` (absolute) or the nominal's
    initial value ± `half_width`."""

    name: str
    index: int
    symbol: str
    unit: str
    key: str
    span: tuple[float, float] | None = None
    half_width: float = 0.0
    limits: tuple[float, float] = (-math.inf, math.inf)  # what a launch can give

    def default_range(self, nominal: float) -> tuple[float, float]:
        if self.span is not None:
            return self.span
        return nominal - self.half_width, nominal + self.half_width


SWEEP_STATES: dict[str, SweepState] = {
    s.name: s
    for s in (
        SweepState("xdot", XDOT, "ẋ", "m/s", "x_dot", span=(6.0, 8.0), limits=(0.0, 30.0)),
        SweepState("zdot", ZDOT, "ż", "m/s", "z_dot", half_width=1.0, limits=(-10.0, 10.0)),
        SweepState("theta", THETA, "θ", "rad", "theta", half_width=0.1, limits=(-1.5, 1.5)),
        SweepState("z", Z, "z", "m", "z", half_width=0.1, limits=(-5.0, 5.0)),
    )
}


def sweep_state(name: str) -> SweepState:
    """The slice called `name` (KeyError naming the known ones otherwise)."""
    try:
        return SWEEP_STATES[name]
    except KeyError:
        raise KeyError(f"unknown state {name!r}; one of {', '.join(SWEEP_STATES)}") from None


@dataclass
class Sweep:
    """Closed-loop final cost and position error against one initial state (paper Fig.
    ic-sweep: ẋ; ż, θ and z are the other slices).

    state: the swept slice's name (SWEEP_STATES); values (S,) its initial values; nominal the
    plan's own; per policy name ("open loop", "LS-TVLQR", "FD-TVLQR"): cost (S,) J, error (S,)
    final distance to x_d [m], tracking (S,) final distance to the nominal's end [m], traj
    (S, N+1, 7). `roa` is the interval of the state around the nominal whose error stays
    under `tolerance` (None if the nominal's own does not)."""

    state: str
    values: np.ndarray
    nominal: float
    tolerance: float
    cost: dict[str, np.ndarray]
    error: dict[str, np.ndarray]
    tracking: dict[str, np.ndarray]
    traj: dict[str, np.ndarray]

    @property
    def spec(self) -> SweepState:
        return SWEEP_STATES[self.state]

    def roa(self, name: str, tracking: bool = False) -> tuple[float, float] | None:
        ok = (self.tracking if tracking else self.error)[name] < self.tolerance
        i = int(np.argmin(np.abs(self.values - self.nominal)))
        if not ok[i]:
            return None
        lo = hi = i
        while lo > 0 and ok[lo - 1]:
            lo -= 1
        while hi < len(ok) - 1 and ok[hi + 1]:
            hi += 1
        return float(self.values[lo]), float(self.values[hi])

    def summary(self) -> dict:
        """JSON: the values under the state's key ("x_dot", "z_dot", "theta", "z") and the
        regions of attraction under "roa_<key>" / "tracking_roa_<key>"."""
        key = self.spec.key
        return {
            "state": self.state,
            key: self.values.tolist(),
            "tolerance_m": self.tolerance,
            "policies": {
                n: {
                    "cost": self.cost[n].tolist(),
                    "position_error_m": self.error[n].tolist(),
                    "tracking_error_m": self.tracking[n].tolist(),
                    f"roa_{key}": self.roa(n),
                    f"tracking_roa_{key}": self.roa(n, tracking=True),
                }
                for n in self.cost
            },
        }


def sweep_initial_state(
    planner: PerchPlanner,
    base: BatchState,
    plan: Plan,
    fd_gains: np.ndarray,
    state: str,
    values: np.ndarray,
    ring: RingEvent | None = None,
    tolerance: float = 0.05,
) -> Sweep:
    """Fly the plan from the nominal's initial state with `state` set to each of `values`,
    open loop, with LS-TVLQR and with FD-TVLQR."""
    index = sweep_state(state).index
    values = np.asarray(values, float)
    x0 = np.tile(plan.x_nominal[0], (len(values), 1))
    x0[:, index] = values
    laws = {
        "open loop": None,
        "LS-TVLQR": plan.feedback_law(),
        "FD-TVLQR": FeedbackLaw(plan.x_nominal[:-1], fd_gains, plan.u_nominal),
    }
    out = Sweep(state, values, float(plan.x_nominal[0, index]), tolerance, {}, {}, {}, {})
    for name, law in laws.items():
        traj = planner.closed_loop(base, x0, law, plan.u_nominal, ring).traj
        out.traj[name] = traj
        out.cost[name] = terminal_cost(traj[:, -1], planner.target, planner.weights)
        out.error[name] = position_error(traj, planner.target)
        out.tracking[name] = position_error(traj, plan.x_nominal[-1])
    return out


def sweep_initial_speed(
    planner: PerchPlanner,
    base: BatchState,
    plan: Plan,
    fd_gains: np.ndarray,
    x_dot: np.ndarray,
    ring: RingEvent | None = None,
    tolerance: float = 0.05,
) -> Sweep:
    """The initial-ẋ sweep (sweep_initial_state over "xdot")."""
    return sweep_initial_state(planner, base, plan, fd_gains, "xdot", x_dot, ring, tolerance)


def ring_from(disturbance, dt: float, start_time: float = 0.0) -> RingEvent | None:
    """The mission's ring as an event relative to a plan starting at `start_time` [s]; one
    fired before it enters at step 0, where it has flown by then."""
    if disturbance is None:
        return None
    lead = disturbance.inject_time - start_time
    if lead < 0:
        return RingEvent(0, disturbance.ring().after(-lead))
    return RingEvent(int(round(lead / dt)), disturbance.ring())


def with_prefix(prefix: np.ndarray | None, u: np.ndarray) -> np.ndarray:
    """(K, d + T): the in-flight rates `prefix` (d,) before each row of u (K, T)."""
    if prefix is None or len(prefix) == 0:
        return u
    return np.concatenate([np.tile(np.asarray(prefix, float), (len(u), 1)), u], axis=1)


def delay_steps(latency_s: float, dt: float) -> int:
    """The actuation delay d in model steps: how many steps from a step's start are already
    commanded then (a command sent at t acts from the step whose middle minus the latency is
    at or after t, `NMPC.actuated_rate`): ⌈L/Δt − ½⌉, 3 for 30 ms at 10 ms."""
    return max(math.ceil(latency_s / dt - 0.5 - 1e-9), 0)


def position_error(traj: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Final position error |(x, z)_f − (x_d, z_d)| [m] of trajectories (..., N+1, 7)."""
    return np.hypot(traj[..., -1, X] - target[X], traj[..., -1, Z] - target[Z])


def _jsonable(d):
    if isinstance(d, dict):
        return {k: _jsonable(v) for k, v in d.items()}
    if isinstance(d, tuple | list):
        return [_jsonable(v) for v in d]
    return d
