"""The real-time two-rate NMPC (paper §IV-C).

Control side (`NMPC`, at the mocap rate): apply the latest TVLQR policy to the estimated state
and step the controller's own vortex model with the observed rigid-body motion, so that the
wake state is known when a replan starts. Planning side (`replan`, at 10 Hz): project that
vortex state forward over the planning latency with the current closed-loop policy,
warm-start MPPI from the previous mean, build the new policy and hand it back. A reply that
arrives after the step it was planned from is late: the old policy stays and it is logged.

Taichi kernels hold the GIL for their whole run, so in real time the planner is its own
process (`PlannerProcess`), exchanging requests and replies through a pipe; with `--fast`
the same `replan` runs in lock-step, its reply taking effect after the modeled latency.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import signal
import time
from dataclasses import dataclass, field

import numpy as np

from .model import Ring
from .perching import PerchPlanner, Plan
from .planner import shift
from .rollout import BatchState, FeedbackLaw, Simulator


class PlannerError(RuntimeError):
    """The planning process failed; str() is the one-line message."""


def plan_is_finite(plan: Plan) -> bool:
    """Nominal, input and gains all finite: the policy's command stays finite over the plan."""
    return all(np.isfinite(a).all() for a in (plan.x_nominal, plan.u_nominal, plan.gains))


@dataclass(frozen=True)
class ControllerConfig:
    rate_hz: float = 120.0  # control loop = mocap rate
    replan_hz: float = 10.0
    planning_latency_s: float = 0.1  # the projection horizon and the replan deadline
    min_replan_steps: int = 5  # no replan with fewer steps left
    launch_speed: float = 3.0  # arm when the estimated ẋ exceeds it [m/s] (hardware)
    safety_box: tuple[float, float, float, float] = (-1.0, 6.0, -2.0, 2.0)  # x, x, z, z [m]
    stale_mocap_s: float = 0.05
    estimator_discount: float = 0.5
    link_latency_s: float = 0.03  # PC → relay → receiver → servo, for the servo model
    mocap_latency_s: float = 0.008  # camera to PC, extrapolated by the estimator


@dataclass
class ReplanRequest:
    id: int
    t: float  # controller time of the request [s since launch]
    step: int  # model steps since launch at the request (the vortex state's step)
    start_step: int  # the new plan acts from here: ⌈(t + latency)/Δt⌉
    horizon_end: int  # the perch's final step N
    glider: np.ndarray  # estimated x_g
    vortex: BatchState  # the controller's vortex model (batch 1)
    law: FeedbackLaw  # the current policy from `step` on
    mean: np.ndarray  # MPPI warm start from `step` on


@dataclass
class ReplanReply:
    id: int
    start_step: int  # the plan's row 0 acts at this step
    plan: Plan
    projected: np.ndarray  # (L+1, 7) the projection over the latency
    mean: np.ndarray  # optimized MPPI mean from start_step on
    compute_s: float


def replan(
    planner: PerchPlanner, req: ReplanRequest, iterations: int, min_steps: int
) -> ReplanReply | None:
    """One planning cycle; None when too few steps are left to plan."""
    t0 = time.perf_counter()
    start = req.start_step
    latency_steps = start - req.step
    remaining = req.horizon_end - start
    if remaining < min_steps:
        return None
    state = req.vortex.tile(1)
    state.glider[:] = req.glider
    projected = planner.sim.rollout(state, np.zeros((1, latency_steps)), feedback=req.law).traj[0]
    mean = shift(req.mean, latency_steps, remaining)
    plan = planner.plan(state, mean, iterations=iterations)
    return ReplanReply(req.id, start, plan, projected, plan.mppi.mean, time.perf_counter() - t0)


@dataclass
class ActivePolicy:
    start_step: int
    plan: Plan
    law: FeedbackLaw
    id: int = 0


@dataclass
class ReplanLog:
    id: int
    t_request: float
    start_step: int
    t_reply: float | None = None
    compute_s: float | None = None
    late: bool = False
    skipped: str | None = None
    nominal: np.ndarray | None = None
    projected: np.ndarray | None = None


class NMPC:
    """The control side. Times are seconds since launch; steps are model steps of Δt."""

    def __init__(
        self,
        model: Simulator,
        config: ControllerConfig,
        plan: Plan,
        horizon: int,
        x0: np.ndarray,
        u_limit: float,
    ) -> None:
        self.model, self.config, self.horizon = model, config, horizon
        self.dt = model.dt
        self.vortex = model.initial_state(x0)
        self.model_step = 0
        self.u_limit = u_limit
        self.policy = ActivePolicy(0, plan, plan.feedback_law())
        self.mean = plan.u_nominal.copy()
        self.mean_start = 0
        self.replans: list[ReplanLog] = []

    def observe(self, t: float, x_hat: np.ndarray) -> bool:
        """Step the vortex model with the observed motion up to time t; True if it stepped."""
        stepped = False
        while (self.model_step + 1) * self.dt <= t + 1e-9 and self.model_step < self.horizon:
            self.model.rollout(self.vortex, kinematics=x_hat[None, None, :])
            self.model_step += 1
            stepped = True
        return stepped

    def command(self, t: float, x_hat: np.ndarray) -> float:
        """u = ū_k − H_k (x̂ − x̄_k) of the active policy at the step of time t [rad/s]."""
        row = int(t / self.dt + 1e-9) - self.policy.start_step
        law = self.policy.law
        if not 0 <= row < len(law.u_ref):
            return 0.0
        u = law.u_ref[row] - law.gains[row] @ (x_hat - law.x_ref[row])
        return float(np.clip(u, -self.u_limit, self.u_limit))

    def request(self, t: float, x_hat: np.ndarray, req_id: int) -> ReplanRequest:
        step = self.model_step
        start = max(math.ceil((t + self.config.planning_latency_s) / self.dt - 1e-9), step + 1)
        row = max(step - self.policy.start_step, 0)
        law = self.policy.law.shifted(min(row, len(self.policy.law.u_ref)))
        if len(law.u_ref) < start - step:  # hold the last row past the plan's end
            pad = start - step - len(law.u_ref)
            law = FeedbackLaw(
                np.vstack([law.x_ref, np.repeat(self.policy.law.x_ref[-1:], pad, 0)]),
                np.vstack([law.gains, np.zeros((pad, law.gains.shape[1]))]),
                np.concatenate([law.u_ref, np.zeros(pad)]),
            )
        mean = shift(self.mean, step - self.mean_start, self.horizon - step)
        self.replans.append(ReplanLog(req_id, t, start))
        return ReplanRequest(
            req_id, t, step, start, self.horizon, x_hat.copy(), self.vortex.copy(), law, mean
        )

    def accept(self, reply: ReplanReply | None, t: float, req_id: int) -> bool:
        """Switch to the reply's policy unless it is late (after its start step)."""
        log = next(r for r in self.replans if r.id == req_id)
        log.t_reply = t
        if reply is None:
            log.skipped = "too few steps left"
            return False
        log.compute_s = reply.compute_s
        log.nominal, log.projected = reply.plan.x_nominal, reply.projected
        if not plan_is_finite(reply.plan):  # a diverged rollout must never reach the servo
            log.skipped = "plan not finite"
            return False
        if t > reply.start_step * self.dt + 1e-9:
            log.late = True
            return False
        self.policy = ActivePolicy(
            reply.start_step, reply.plan, reply.plan.feedback_law(), reply.id
        )
        self.mean, self.mean_start = reply.mean, reply.start_step
        return True

    def inject_ring(self, ring: Ring) -> None:
        """The detected ring enters the controller's vortex model (compensated condition)."""
        self.model.inject(self.vortex, ring)


def _planner_main(conn, mission_data: dict, threads: int | None, iterations: int) -> None:
    """The planner process. Ctrl-C is the control process's to handle (it sends neutral and
    writes the log, then closes us), so SIGINT is ignored here; any error goes back over
    the pipe as one line instead of a traceback on the operator's terminal."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        from . import perching, runtime, scenarios
        from .missions import parse_mission

        runtime.init("cpu", "f32", threads)
        mission = parse_mission(mission_data)
        sim = scenarios.simulator_for(mission)
        planner = perching.PerchPlanner(sim, perching.replan_settings_from(mission))
        min_steps = ControllerConfig().min_replan_steps
        x0 = np.asarray(mission.simulation.initial_state, float)  # compile before launch
        n = mission.planner.horizon_steps
        warm = planner.plan(sim.initial_state(x0), np.zeros(n), iterations=1)
        sim.rollout(sim.initial_state(x0), np.zeros((1, 2)), feedback=warm.feedback_law())
        conn.send("ready")
        while True:
            req = conn.recv()
            if req is None:
                return
            reply = replan(planner, req, iterations, min_steps)
            conn.send((req.id, reply))
    except (EOFError, BrokenPipeError):
        return  # the control process is gone
    except Exception as err:  # noqa: BLE001 - every failure is reported, as one line
        line = (str(err).splitlines() or [""])[0][:160]
        try:
            conn.send(("error", f"{type(err).__name__}: {line}"))
        except (OSError, BrokenPipeError):
            pass


@dataclass
class PlannerProcess:
    """The planning thread of the paper as a process (Taichi holds the GIL in kernels)."""

    mission_data: dict
    iterations: int
    threads: int | None = 1
    busy: int | None = None  # id of the request in flight
    _conn: object = field(default=None, repr=False)
    _proc: object = field(default=None, repr=False)

    def start(self, timeout: float = 60.0) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_planner_main,
            args=(child, self.mission_data, self.threads, self.iterations),
            daemon=True,
        )
        self._proc.start()
        try:
            first = self._conn.recv() if self._conn.poll(timeout) else None
        except (EOFError, OSError):
            first = None
        if isinstance(first, tuple) and first[:1] == ("error",):
            raise PlannerError(f"the planner process failed to start: {first[1]}")
        if first != "ready":
            raise PlannerError(f"the planner process did not start ({self._exit()})")

    def _exit(self) -> str:
        self._proc.join(0.5)
        code = self._proc.exitcode
        return "still running" if code is None else f"exit code {code}"

    def submit(self, req: ReplanRequest) -> bool:
        if self.busy is not None:
            return False
        try:
            self._conn.send(req)
        except (OSError, EOFError):
            raise PlannerError(f"the planner process died ({self._exit()})") from None
        self.busy = req.id
        return True

    def poll(self) -> list[tuple[int, ReplanReply | None]]:
        """Replies that have arrived. PlannerError when the planner failed or died: a dead
        process shows as the end of its pipe (its exit code says how it ended)."""
        out = []
        try:
            while self._conn.poll():
                msg = self._conn.recv()
                if isinstance(msg, tuple) and msg[:1] == ("error",):
                    raise PlannerError(f"the planner failed: {msg[1]}")
                out.append(msg)
                self.busy = None
        except (EOFError, OSError):
            raise PlannerError(f"the planner process died ({self._exit()})") from None
        if self.busy is not None and not self._proc.is_alive():
            raise PlannerError(f"the planner process died ({self._exit()})")
        return out

    def close(self) -> None:
        if self._proc is None:
            return
        try:
            self._conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        self._proc.join(2.0)
        if self._proc.is_alive():
            self._proc.terminate()
