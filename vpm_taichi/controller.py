"""The real-time two-rate NMPC (paper §IV-C).

Control side (`NMPC`, at the mocap rate): apply the latest TVLQR policy to the estimated state
and step the controller's own vortex model with the observed rigid-body motion, so that the
wake state is known when a replan starts. Planning side (`replan`, at 10 Hz): project that
vortex state forward over the planning latency with the current closed-loop policy,
warm-start MPPI from the previous mean, build the new policy and hand it back. A reply that
arrives after the step it was planned from is late: the old policy stays and it is logged.

One clock: model step k (which starts at k·Δt) is driven by the estimate at k·Δt, linearly
interpolated between the mocap frames around it, and a replan request carries the vortex
state and the glider estimate at the same instant (the model's step).

The actuation delay (`link_latency_s`, d = latency/Δt steps) is part of the plant: a command
sent at step k moves the elevator at step k + d. The planner rolls out the commands already
sent first (the request's `committed` rates), projects the rest of the latency with the
current policy, and plans the inputs after the d rates in flight at its start step
(`PerchPlanner.plan(prefix=…)`). The TVLQR acts through an exact predictor (equivalent to
TVLQR on the delay-augmented state for a pure input delay): the state at k + d is predicted
from the estimate at k with the fitted A_j, B_j and the commands in flight, and the command
sent now is ū_{k+d} − H_{k+d} (x̂_{k+d|k} − x̄_{k+d}).

Taichi kernels hold the GIL for their whole run, so in real time the planner is its own
process (`PlannerProcess`), exchanging requests and replies through a pipe; with `--fast`
the same `replan` runs in lock-step, its reply taking effect after the modeled latency.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import signal
import time
from dataclasses import dataclass, field, replace

import numpy as np

from .glider import PHI, GliderParams
from .model import Ring, VPMParams
from .mppi import shift, terminal_cost
from .perching import PerchPlanner, PerchSettings, Plan, delay_steps, position_error
from .policy import applied_rates
from .rollout import BatchState, FeedbackLaw, Simulator


class PlannerError(RuntimeError):
    """The planning process failed; str() is the one-line message."""


def plan_is_finite(plan: Plan) -> bool:
    """Nominal, input and gains all finite: the policy's command stays finite over the plan."""
    return all(np.isfinite(a).all() for a in (plan.x_nominal, plan.u_nominal, plan.gains))


@dataclass(frozen=True)
class ControllerConfig:
    """The NMPC and its estimator and safety limits; the mission's `controller:`
    (`missions.ControllerSection` takes its defaults from here)."""

    rate_hz: float = 120.0  # control loop = mocap rate
    replan_hz: float = 10.0
    planning_latency_s: float = 0.1  # the projection horizon and the replan deadline
    replan_iterations: int = 3  # MPPI iterations per replan in flight
    min_replan_steps: int = 5  # no replan with fewer steps left
    launch_speed: float = 3.0  # arm when the estimated ẋ exceeds it [m/s] (hardware)
    safety_box: tuple[float, float, float, float] = (-1.0, 6.0, -2.0, 2.0)  # x, x, z, z [m]
    stale_mocap_s: float = 0.05
    estimator_discount: float = 0.5
    link_latency_s: float = 0.03  # PC → relay → receiver → servo, for the servo model
    mocap_latency_s: float = 0.008  # camera to PC, extrapolated by the estimator
    trigger_threshold_pa: float = 15.0  # pressure over the baseline that detects the ring
    trigger_baseline_tau_s: float = 1.0  # the baseline's time constant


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
    committed: np.ndarray = field(default_factory=lambda: np.zeros(0))  # rates sent, from `step`
    delay: int = 0  # d: the actuation delay [steps]


@dataclass
class ReplanReply:
    id: int
    start_step: int  # the plan's row 0 acts at this step
    plan: Plan
    projected: np.ndarray  # (L+1, 7) the projection over the latency
    mean: np.ndarray  # optimized MPPI mean from start_step on
    compute_s: float
    cost: float = math.nan  # J of the nominal
    predicted_error: float = math.nan  # the nominal's final distance to the perch [m]


def _project(sim: Simulator, state: BatchState, req: ReplanRequest, n0: int, n1: int):
    """Advance `state` over steps [n0, n1) after the request's step: the committed rates
    first (already sent), then the current closed-loop policy. Returns the trajectory."""
    c = len(req.committed)
    a = min(max(c, n0), n1)
    parts = []
    if a > n0:
        parts.append(sim.rollout(state, req.committed[None, n0:a]).traj[0])
    if n1 > a:
        parts.append(sim.rollout(state, np.zeros((1, n1 - a)), feedback=req.law.shifted(a)).traj[0])
    if not parts:
        return state.glider.astype(float).copy()
    return np.concatenate([parts[0]] + [p[1:] for p in parts[1:]])


def replan(
    planner: PerchPlanner, req: ReplanRequest, iterations: int, min_steps: int
) -> ReplanReply | None:
    """One planning cycle; None when too few steps are left to plan."""
    t0 = time.perf_counter()
    start = req.start_step
    latency_steps = start - req.step
    remaining = req.horizon_end - start
    if remaining < min_steps + req.delay:
        return None
    state = req.vortex.tile(1)
    state.glider[:] = req.glider
    projected = _project(planner.sim, state, req, 0, latency_steps)
    prefix = None
    if req.delay > 0:  # the rates that will be in flight at the start step
        ahead = state.copy()
        tail = _project(planner.sim, ahead, req, latency_steps, latency_steps + req.delay)
        prefix = applied_rates(tail, planner.sim.dt)
    mean = shift(req.mean, latency_steps, remaining)
    plan = planner.plan(state, mean, iterations=iterations, prefix=prefix)
    plan = replace(plan, mppi=None)  # its samples (~0.5 MB) need not cross the pipe
    xf = plan.x_nominal[-1]
    return ReplanReply(
        req.id,
        start,
        plan,
        projected,
        plan.warm_start,
        time.perf_counter() - t0,
        float(terminal_cost(xf, planner.target, planner.weights)),
        float(position_error(plan.x_nominal, planner.target)),
    )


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
    event: str | None = None  # what started it off the 10 Hz grid ("ring")
    cost: float | None = None  # J of the reply's nominal
    predicted_error: float | None = None  # its final distance to the perch [m]
    accepted: bool = False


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
        self.delay = delay_steps(config.link_latency_s, self.dt)  # d
        self.vortex = model.initial_state(x0)
        self.model_step = 0
        self.u_limit = u_limit
        self.policy = ActivePolicy(0, plan, plan.feedback_law())
        self.policies = [self.policy]  # by start step: the one covering a step acts there
        self.mean = (plan.warm_start if plan.warm_start is not None else plan.u_nominal).copy()
        self.mean_start = 0
        self.replans: list[ReplanLog] = []
        self.frames: list[tuple[float, np.ndarray]] = []  # (t, x̂) of recent frames
        self.sent: list[tuple[float, float]] = [(-math.inf, 0.0)]  # (t, φ̇ commanded)

    # -- one clock ------------------------------------------------------------------------
    def estimate_at(self, tau: float) -> np.ndarray:
        """x̂ at time τ: linear between the frames around it (held before the first and
        extrapolated at the last frame's rates after the last)."""
        fr = self.frames
        if tau <= fr[0][0]:
            return fr[0][1].copy()
        for (ta, xa), (tb, xb) in zip(fr[:-1], fr[1:], strict=True):
            if tau <= tb:
                w = (tau - ta) / (tb - ta) if tb > ta else 1.0
                return xa + w * (xb - xa)
        t1, x1 = fr[-1]
        out = x1.copy()
        out[:3] += (tau - t1) * x1[4:]  # x, z, θ move with ẋ, ż, θ̇
        return out

    def observe(self, t: float, x_hat: np.ndarray) -> bool:
        """Step the vortex model up to time t, step k with the estimate at k·Δt; True if it
        stepped."""
        if not self.frames or t > self.frames[-1][0]:
            self.frames.append((t, np.asarray(x_hat, float).copy()))
        stepped = False
        while (self.model_step + 1) * self.dt <= t + 1e-9 and self.model_step < self.horizon:
            x_k = self.estimate_at(self.model_step * self.dt)
            self.model.rollout(self.vortex, kinematics=x_k[None, None, :])
            self.model_step += 1
            stepped = True
        keep = self.model_step * self.dt - 2 * self.dt  # the frames a later step may need
        while len(self.frames) > 2 and self.frames[1][0] <= keep:
            self.frames.pop(0)
        return stepped

    # -- the delayed plant ----------------------------------------------------------------
    def _covering(self, step: int) -> ActivePolicy | None:
        """The newest policy whose start step is at or before `step`."""
        for pol in reversed(self.policies):
            if pol.start_step <= step:
                return pol
        return None

    def actuated_rate(self, step: int) -> float:
        """φ̇ acting over model step `step`: the command sent d steps earlier (at the step's
        middle minus the link latency)."""
        tau = (step + 0.5) * self.dt - self.config.link_latency_s
        u = 0.0
        for ts, us in reversed(self.sent):
            if ts <= tau + 1e-9:
                u = us
                break
        return u

    def acting_step(self, t: float) -> int:
        """The first model step over which a command sent at t acts (`actuated_rate`'s rule:
        the step whose middle minus the link latency is at or after t)."""
        return math.ceil((t + self.config.link_latency_s) / self.dt - 0.5 - 1e-9)

    def predict(self, t: float, x_hat: np.ndarray) -> tuple[int, np.ndarray]:
        """(j, x̂_{j|k}): the step j a command sent now acts at and the state then, from the
        estimate at step k's time (k·Δt ≤ t) through each step's fitted A_i, B_i with the
        rates in flight. x_hat is the estimate at t (the latest frame, already observed)."""
        k = int(t / self.dt + 1e-9)
        acts = self.acting_step(t)
        x = self.estimate_at(k * self.dt) if self.frames else np.asarray(x_hat, float).copy()
        for j in range(k, acts):
            pol = self._covering(j)
            row = j - pol.start_step if pol is not None else -1
            plan = pol.plan if pol is not None else None
            if plan is None or plan.A is None or not 0 <= row < len(plan.u_nominal):
                x = self._coast(x, self.actuated_rate(j))
                continue
            xn, un = plan.x_nominal, plan.u_nominal
            du = self.actuated_rate(j) - un[row]
            x = xn[row + 1] + plan.A[row] @ (x - xn[row]) + plan.B[row, :, 0] * du
        return acts, x

    def _coast(self, x: np.ndarray, u: float) -> np.ndarray:
        """Outside any fitted model: kinematics only (positions with their rates, φ with u)."""
        out = x.copy()
        out[:3] += self.dt * x[4:]
        out[PHI] += self.dt * u
        return out

    def command(self, t: float, x_hat: np.ndarray) -> float:
        """u = ū_j − H_j (x̂_{j|k} − x̄_j), j = k + d the step it acts at [rad/s]."""
        j, x = self.predict(t, x_hat)
        pol = self._covering(j)
        if pol is None:
            return 0.0
        row = j - pol.start_step
        law = pol.law
        if not 0 <= row < len(law.u_ref):
            return 0.0
        u = law.u_ref[row] - law.gains[row] @ (x - law.x_ref[row])
        return float(np.clip(u, -self.u_limit, self.u_limit))

    def record_sent(self, t: float, rate: float) -> None:
        """The elevator rate the command sent at t makes the servo follow (after clipping)."""
        self.sent.append((t, rate))
        # keep what a step may still read (`actuated_rate`: sent up to L + Δt before it)
        old = t - self.config.link_latency_s - 2 * self.dt
        while len(self.sent) > 2 and self.sent[1][0] < old:
            del self.sent[0]

    def request(
        self, t: float, x_hat: np.ndarray, req_id: int, event: str | None = None
    ) -> ReplanRequest:
        """A replan from the model's step: its vortex state and the estimate at its time."""
        step = self.model_step
        start = max(math.ceil((t + self.config.planning_latency_s) / self.dt - 1e-9), step + 1)
        d = self.delay
        law = self._law_over(step, start - step + d)
        # rates already sent act over the steps whose (middle − latency) is before now (at
        # equality this frame's command, sent after the request, acts there)
        committed = []
        j = step
        while (j + 0.5) * self.dt - self.config.link_latency_s < t - 1e-9 and d > 0:
            committed.append(self.actuated_rate(j))
            j += 1
        # A reply taken before its start step leaves its mean starting after `step`; the
        # planner drops the steps before its own start, which is at or after that one.
        lead = max(self.mean_start - step, 0)
        mean = np.concatenate(
            [
                np.full(lead, self.mean[0] if len(self.mean) else 0.0),
                shift(self.mean, max(step - self.mean_start, 0), self.horizon - step - lead),
            ]
        )
        self.replans.append(ReplanLog(req_id, t, start, event=event))
        return ReplanRequest(
            req_id,
            t,
            step,
            start,
            self.horizon,
            self.estimate_at(step * self.dt),
            self.vortex.copy(),
            law,
            mean,
            np.asarray(committed, float),
            d,
        )

    def _law_over(self, step: int, n: int) -> FeedbackLaw:
        """The law in force over steps step … step + n − 1, each from the policy covering it
        (a reply taken before its start step does not act before it); past a plan's end its
        last reference is held without feedback."""
        rows = []
        for j in range(step, step + n):
            pol = self._covering(j) or self.policies[0]
            law, r = pol.law, j - pol.start_step
            if 0 <= r < len(law.u_ref):
                rows.append((law.x_ref[r], law.gains[r], law.u_ref[r]))
            else:
                rows.append((law.x_ref[-1], np.zeros_like(law.gains[-1]), 0.0))
        x_ref, gains, u_ref = (np.array(c, float) for c in zip(*rows, strict=True))
        return FeedbackLaw(x_ref, gains, u_ref)

    def reference(self, t: float) -> np.ndarray:
        """x̄ at time t: the nominal of the policy covering its step (logged beside x̂)."""
        return self._law_over(int(t / self.dt + 1e-9), 1).x_ref[0].copy()

    def supersede(self, req_id: int, t: float) -> None:
        """A replan in flight when the ring arrived: its reply will be dropped."""
        log = next(r for r in self.replans if r.id == req_id)
        log.t_reply, log.skipped = t, "superseded by the ring"

    def accept(self, reply: ReplanReply | None, t: float, req_id: int) -> bool:
        """Switch to the reply's policy unless it is late (after its start step)."""
        log = next(r for r in self.replans if r.id == req_id)
        if log.skipped is not None:  # superseded
            return False
        log.t_reply = t
        if reply is None:
            log.skipped = "too few steps left"
            return False
        log.compute_s = reply.compute_s
        log.nominal, log.projected = reply.plan.x_nominal, reply.projected
        log.cost, log.predicted_error = reply.cost, reply.predicted_error
        if not plan_is_finite(reply.plan):  # a diverged rollout must never reach the servo
            log.skipped = "plan not finite"
            return False
        if t > reply.start_step * self.dt + 1e-9:
            log.late = True
            return False
        self.policy = ActivePolicy(
            reply.start_step, reply.plan, reply.plan.feedback_law(), reply.id
        )
        self.policies = [p for p in self.policies if p.start_step < reply.start_step][-2:]
        self.policies.append(self.policy)
        self.mean, self.mean_start = reply.mean, reply.start_step
        log.accepted = True
        return True

    def inject_ring(self, ring: Ring, t: float) -> None:
        """The ring, where it is at time t, enters the controller's vortex model, whose
        state is at its step's time (≤ t): moved back there along its path."""
        self.model.inject(self.vortex, ring.after(self.model_step * self.dt - t))


@dataclass(frozen=True)
class PlannerSetup:
    """What the planner process builds its planner from: plain, picklable settings (no
    mission to re-parse in the child). `settings` are the replans' (their sample counts)."""

    glider: GliderParams
    vpm: VPMParams
    dt: float
    settings: PerchSettings
    x0: tuple[float, ...]  # the launch state: the kernels compile on it before launch
    iterations: int
    min_replan_steps: int


def error_line(err: BaseException) -> str:
    """`Type: first line` of an exception (at most 160 characters of it), for one-line reports."""
    line = (str(err).splitlines() or [""])[0][:160]
    return f"{type(err).__name__}: {line}"


def _planner_main(conn, setup: PlannerSetup, threads: int | None) -> None:
    """The planner process. Ctrl-C is the control process's to handle (it sends neutral and
    writes the log, then closes us), so SIGINT is ignored here; any error goes back over
    the pipe as one line instead of a traceback on the operator's terminal."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # blocked since its start
    try:
        from . import runtime

        runtime.init("cpu", "f32", threads)
        sim = Simulator(setup.glider, setup.vpm, setup.dt)
        planner = PerchPlanner(sim, setup.settings)
        x0 = np.asarray(setup.x0, float)  # compile before launch
        n = setup.settings.horizon_steps
        warm = planner.plan(sim.initial_state(x0), np.zeros(n), iterations=1)
        sim.rollout(sim.initial_state(x0), np.zeros((1, 2)), feedback=warm.feedback_law())
        conn.send("ready")
        while True:
            req = conn.recv()
            if req is None:
                return
            reply = replan(planner, req, setup.iterations, setup.min_replan_steps)
            conn.send((req.id, reply))
    except (EOFError, BrokenPipeError):
        return  # the control process is gone
    except Exception as err:  # noqa: BLE001 - every failure is reported, as one line
        try:
            conn.send(("error", error_line(err)))
        except (OSError, BrokenPipeError):
            pass


@contextlib.contextmanager
def _sigint_blocked():
    """SIGINT blocked for the block: a child started in it inherits the mask (and unblocks
    it once it ignores SIGINT), and a Ctrl-C meanwhile reaches this process after it."""
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


@dataclass
class PlannerProcess:
    """The planning thread of the paper as a process (Taichi holds the GIL in kernels)."""

    setup: PlannerSetup
    threads: int | None = 1
    busy: int | None = None  # id of the request in flight
    _conn: object = field(default=None, repr=False)
    _proc: object = field(default=None, repr=False)

    def start(self, timeout: float = 60.0) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_planner_main,
            args=(child, self.setup, self.threads),
            daemon=True,
        )
        try:
            # The child ignores SIGINT only once its imports are done: a Ctrl-C before that
            # printed its traceback. Blocked from its first instruction, it waits till then.
            with _sigint_blocked():
                self._proc.start()
            child.close()  # ours closed: a child that dies is an EOF, not a 60 s wait
        except Exception as err:  # noqa: BLE001 - e.g. out of processes, an unpicklable setup
            self._proc = None
            raise PlannerError(f"the planner process could not start: {error_line(err)}") from None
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
