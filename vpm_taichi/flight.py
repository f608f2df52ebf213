"""`vpm fly`: one perch flown by the NMPC, against the simulated world or the real glider.

The loop is the same for both backends: a mocap pose → the estimator → the controller's
vortex model → the pressure trigger → replans at 10 Hz → the TVLQR command → the elevator
angle over the serial link. `fast=True` runs lock-step in simulated time (deterministic for a
seed, the planner inline with its reply taking effect after the modeled latency); otherwise
the loop runs in real time against the wall clock with the planner in its own process.
On every exit the elevator goes neutral and the port is closed.

Faults end the flight, never the log: a hardware failure, a pose or estimate that is not
finite, Ctrl-C (KeyboardInterrupt) and SIGTERM (`FlightInterrupted`, raised by the CLI's
handler) each set `FlightLog.aborted` and `fatal`; the elevator goes neutral, the planner
process is closed, and `fly` returns what was recorded. A planner that fails in the air is
the exception: the control loop does not need it to fly (it tracks the policy it holds, as
the paper's control thread does), so the glider finishes the perch on its last policy instead
of going neutral mid-manoeuvre; `FlightLog.planner_fault` says when and why, and `fatal`
ends the run after this flight.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from . import perching, scenarios
from .controller import (
    NMPC,
    ControllerConfig,
    PlannerError,
    PlannerProcess,
    error_line,
    replan,
)
from .estimator import StateEstimator
from .glider import PHI, XDOT, X, Z
from .hardware import HardwareError, MocapClient, PressureTrigger, RelayLink
from .missions import Mission
from .model import Ring
from .sitl import SimWorld

CONDITIONS = ("undisturbed", "uncompensated", "compensated")


class FlightInterrupted(BaseException):
    """A signal that ends the flight (SIGTERM): raised by a handler, caught by `fly`.
    A BaseException, as KeyboardInterrupt is, so that no `except Exception` swallows it."""

    def __init__(self, signal_name: str) -> None:
        super().__init__(signal_name)
        self.signal_name = signal_name


@contextlib.contextmanager
def signals_deferred() -> Iterator[list[str]]:
    """Ctrl-C and SIGTERM wait for the block (the neutral, the cleanup, writing the log): a
    second interrupt must not lose the flight's record. Yields the names of the signals held
    meanwhile, for the caller to act on after. A no-op off the main thread."""
    held: list[str] = []
    if threading.current_thread() is not threading.main_thread():
        yield held
        return

    def hold(signum, frame):
        held.append("SIGINT" if signum == signal.SIGINT else "SIGTERM")

    previous = {s: signal.signal(s, hold) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield held
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def interrupted_reason(signal_name: str) -> str:
    """`FlightLog.aborted` of a flight ended by that signal."""
    return "interrupted (Ctrl-C)" if signal_name == "SIGINT" else f"terminated ({signal_name})"


#: SITL diagnostic: the true ring enters the controller's model when it is fired (no sensor).
ORACLE = "oracle"


@dataclass
class FlightLog:
    """What one flight recorded. Frame arrays are per control-loop tick."""

    condition: str
    seed: int
    backend: str
    fast: bool
    dt: float
    target: np.ndarray
    t: list[float] = field(default_factory=list)
    estimate: list[np.ndarray] = field(default_factory=list)
    truth: list[np.ndarray] = field(default_factory=list)
    mocap: list[tuple[float, float, float, float]] = field(default_factory=list)  # t, x, z, θ
    reference: list[np.ndarray] = field(default_factory=list)
    phi_cmd: list[float] = field(default_factory=list)
    u: list[float] = field(default_factory=list)
    pressure: list[tuple[float, float]] = field(default_factory=list)
    relay: list[tuple[float, int, int, bool]] = field(default_factory=list)  # t, STATUS
    trigger_t: float | None = None  # the pressure trigger fired
    injected_t: float | None = None  # the ring entered the controller's model
    ring_fired_t: float | None = None
    wake: list[tuple[float, np.ndarray, np.ndarray]] = field(default_factory=list)
    replans: list = field(default_factory=list)
    loop_periods: list[float] = field(default_factory=list)
    aborted: str | None = None
    hardware_reader: bool = False
    fatal: bool = False  # a hardware or planner failure (a safety-box abort is an outcome)
    planner_fault: str | None = None  # the planner failed in flight: flown on its last policy
    planner_fault_t: float | None = None
    interrupted: str | None = None  # "SIGINT" (Ctrl-C) or "SIGTERM" ended the flight
    neutral_sent: bool = False  # the closing neutral frame was written to the relay

    @property
    def failure_reason(self) -> str | None:
        """One line on why this flight ends the run (None if it need not)."""
        if self.aborted is not None:
            return f"flight aborted: {self.aborted}"
        if self.planner_fault is not None:
            return f"{self.planner_fault}; the flight finished on its last policy"
        return None

    def relay_failsafe_reports(self) -> int:
        """STATUS reports in flight with the relay's failsafe on: the transmitter held
        neutral, not the controller's command (in SITL too: its relay reports as the
        firmware does)."""
        return sum(1 for t, _, _, on in self.relay if on and t >= 0.0)

    @property
    def final_state(self) -> np.ndarray | None:
        frames = self.truth or self.estimate
        return frames[-1] if frames else None

    @property
    def final_error(self) -> float:
        """Final distance to the perch [m]; NaN when the flight recorded no frame."""
        x = self.final_state
        if x is None:
            return math.nan
        return float(math.hypot(x[X] - self.target[X], x[Z] - self.target[Z]))

    def replan_stats(self) -> dict:
        done = [r for r in self.replans if r.compute_s is not None]
        late = [r for r in done if r.late]
        return {
            "requested": len(self.replans),
            "answered": len(done),
            "late": len(late),
            "late_share": len(late) / len(done) if done else None,  # none answered: unknown
            "compute_s_median": float(np.median([r.compute_s for r in done])) if done else None,
        }

    def predictions(self) -> list[dict]:
        """Per answered replan: J of its nominal, its predicted final error, whether it
        flew, and the flown final error beside it [m]."""
        return [
            {
                "id": r.id,
                "t_request_s": r.t_request,
                "event": r.event,
                "cost": r.cost,
                "predicted_error_m": r.predicted_error,
                "accepted": r.accepted,
                "skipped": r.skipped,
                "flown_error_m": self.final_error,
            }
            for r in self.replans
            if r.cost is not None or r.skipped is not None
        ]

    def loop_stats(self) -> dict:
        if not self.loop_periods:
            return {}
        p = np.asarray(self.loop_periods)
        return {
            "rate_hz": float(1.0 / p.mean()),
            "period_ms_median": float(1e3 * np.median(p)),
            "jitter_ms_std": float(1e3 * p.std()),
            "period_ms_max": float(1e3 * p.max()),
        }


def offline_plan(m: Mission, planner: perching.PerchPlanner) -> perching.Plan:
    """The pre-launch plan from the nominal launch state, undisturbed (the ring is unknown).
    The elevator holds its launch angle over the first d steps (the link latency): no
    command sent at launch acts before then."""
    sim = planner.sim
    x0 = np.asarray(m.simulation.initial_state, float)
    n = m.planner.horizon_steps
    mean0 = scenarios.elevator_rates(m.simulation.elevator_rate_schedule, n, sim.dt)
    d = perching.delay_steps(m.controller.link_latency_s, sim.dt)
    return planner.plan(
        sim.initial_state(x0),
        mean0,
        iterations=m.planner.offline_iterations,
        prefix=np.zeros(d) if d > 0 else None,
    )


def fly(
    m: Mission,
    *,
    condition: str | None = None,
    seed: int = 0,
    fast: bool = True,
    plan: perching.Plan | None = None,
    threads: int | None = 1,
    record_wake: bool = True,
    link: RelayLink | None = None,
    mocap: MocapClient | None = None,
    on_armed=None,
) -> FlightLog:
    """Fly one perch. A hardware problem ends the flight: the log keeps what was recorded
    until then and says why in `FlightLog.aborted`. Hardware: `link` and `mocap` may come
    already open (`connect_hardware`, checked before planning); `on_armed(message)` is called
    when the glider is tracked on the launcher and may be launched."""
    condition = condition or m.condition
    cfg = m.controller.config()
    sim = scenarios.simulator_for(m)
    plan = plan or offline_plan(m, perching.PerchPlanner(sim, m.perch_settings()))
    planner = perching.PerchPlanner(sim, m.replan_settings())
    target = np.asarray(m.planner.target_state, float)
    log = FlightLog(condition, seed, m.backend, fast, sim.dt, target)
    rng = np.random.default_rng(seed)
    if condition == ORACLE and m.backend != "sim":
        raise ValueError("condition oracle needs backend: sim (it reads the simulated ring)")
    if fast and m.backend != "sim":  # lock-step replans would stall the real control loop
        raise ValueError("fast (lock-step) flights need backend: sim")
    world = None
    if m.backend == "sim":
        world = SimWorld(m.world_setup(), rng, disturbed=condition != "undisturbed")
    log.hardware_reader = False
    port = world.relay.path if world is not None else m.hardware.relay.port
    opened = link is not None
    link = link or RelayLink(m.hardware.relay.config(port))
    proc = None
    try:
        if world is not None:
            world.relay.announce()
        if not opened:
            link.open()
        if world is None and mocap is None:
            mocap = MocapClient(m.hardware.mocap.config())
            mocap.connect()
        if not fast:
            proc = PlannerProcess(m.planner_setup(), threads)
            proc.start()
            _warm_up(sim, world)
        x0 = np.asarray(m.simulation.initial_state, float)
        detected = m.disturbance.detected_ring() if m.disturbance is not None else None
        _Flight(
            x0, detected, cfg, sim, planner, plan, log, world, mocap, link, proc,
            fast, condition, record_wake,
        ).run(on_armed)  # fmt: skip
    except (HardwareError, PlannerError) as err:
        log.aborted = str(err)
        log.fatal = True
    except KeyboardInterrupt:
        log.aborted, log.fatal, log.interrupted = interrupted_reason("SIGINT"), True, "SIGINT"
    except FlightInterrupted as sig:
        log.aborted, log.fatal = interrupted_reason(sig.signal_name), True
        log.interrupted = sig.signal_name
    finally:
        with signals_deferred() as held:
            log.neutral_sent = link.close()  # neutral first
            if proc is not None:
                proc.close()  # up to 2 s while a replan runs
            if world is not None:
                log.ring_fired_t = world.ring.t_fire if world.ring is not None else None
                world.close()
            if mocap is not None and not mocap.close():
                log.hardware_reader = True  # a backend thread is stuck in C++: os._exit
        if held and log.interrupted is None:  # it came as the flight ended: still its end
            log.fatal, log.interrupted = True, held[0]
            log.aborted = log.aborted or interrupted_reason(held[0])  # a fault stays the reason
    return log


def connect_hardware(m: Mission) -> tuple[RelayLink, MocapClient]:
    """Open the relay and the mocap stream before planning (so a missing port or a silent
    server costs seconds, not a plan); HardwareError with the one-line reason otherwise."""
    link = RelayLink(m.hardware.relay.config())
    link.open()
    mocap = MocapClient(m.hardware.mocap.config())
    try:
        mocap.connect()
    except BaseException:
        link.close()
        mocap.close()
        raise
    return link, mocap


class _Flight:
    """The control loop's state and its stages, one method each, run once per mocap frame.
    Built from settings, not the mission: the launch state x0, the ring the pressure trigger
    puts in the model (`detected`, None without a disturbance), the controller's config."""

    def __init__(
        self,
        x0: np.ndarray,
        detected: Ring | None,
        cfg: ControllerConfig,
        sim,
        planner,
        plan,
        log,
        world,
        mocap,
        link,
        proc,
        fast,
        condition,
        record_wake,
    ):
        self.detected, self.cfg, self.planner, self.log = detected, cfg, planner, log
        self.world, self.mocap, self.link, self.proc = world, mocap, link, proc
        self.fast, self.condition, self.record_wake = fast, condition, record_wake
        g = self.glider = sim.glider_params
        horizon = planner.settings.horizon_steps
        self.t_end = horizon * sim.dt
        self.frame_dt = 1.0 / cfg.rate_hz
        self.x0 = np.asarray(x0, float)
        self.est = StateEstimator(
            cfg.estimator_discount,
            g.elevator_rate_max,
            cfg.link_latency_s,
            self.x0[PHI],
            cfg.mocap_latency_s,
            min_interval=0.5 * self.frame_dt,
        )
        self.nmpc = NMPC(sim, cfg, plan, horizon, self.x0, g.elevator_rate_max)
        log.replans = self.nmpc.replans
        self.trigger = PressureTrigger(cfg.trigger_threshold_pa, cfg.trigger_baseline_tau_s)
        self.phi_cmd = float(self.x0[PHI])
        self.next_replan, self.next_pressure = 1.0 / cfg.replan_hz, 0.0
        self.pending: list = []  # fast mode: (time it takes effect, request id, reply)
        self.req_id = 0
        self.superseded: set[int] = set()  # real time: requests whose replies are dropped
        self.oracle_done = False
        self.event: str | None = None  # the ring entered the model: replan at once
        self.t_prev: float | None = None  # the previous frame's time (elevator integration)
        self.t0_wall = 0.0  # perf_counter at launch (real time: the flight's clock)
        self.world_s = 0.0  # real-time SITL: this tick's wall time in the simulated world

    def run(self, on_armed=None) -> None:
        t0_wall, last_wall = time.perf_counter(), None
        if self.world is None:
            t0, launch, readings = _wait_for_launch(
                self.mocap, self.est, self.cfg, self.link, self.trigger, on_armed
            )
            t0_wall = time.perf_counter()  # the loop's pace counts from the launch
            self.est.shift_clock(-t0)  # onto the flight's clock (t = 0 at launch)
            self.trigger.shift_clock(-t0)
            self.log.pressure += [(t - t0, p) for t, p in readings]
            self.log.mocap += [(t - t0, *rest) for t, *rest in launch]
            self.link.take_reports()  # the launcher's: failsafe on, as no command was sent
        else:
            t0 = 0.0
            self.settle_sensor()
            if on_armed is not None:
                on_armed("launch: the simulated glider leaves the launcher")
            # from the launch too: taken before the sensor settled (up to 1 s waiting on the
            # pty), the first tick found that time flown and the world stepped it at once
            t0_wall = time.perf_counter()
        self.heard_before_launch()
        k = 0
        self.t0_wall = t0_wall
        while (frames := self.poses(k, t0)) is not None:
            if not self.estimate(k, frames):
                break
            t = frames[-1][0]
            x_hat = self.est.state()
            if not np.isfinite(x_hat).all():
                self.log.aborted = f"state estimate not finite at t = {t:.3f} s"
                self.log.fatal = True
                break
            self.observe(t, x_hat)
            self.sense_ring(t)
            self.replan(t, x_hat)
            if not self.command(t, x_hat):
                break
            k += 1
            if not self.fast:  # pace the loop; periods are start-to-start
                wait = t0_wall + k * self.frame_dt - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
                start = time.perf_counter()
                if last_wall is not None:
                    self.log.loop_periods.append(start - last_wall)
                last_wall = start
        self.finish()

    def poses(self, k: int, t0: float) -> list[tuple] | None:
        """The mocap frames (t, x, z, θ) that arrived since tick k − 1, oldest first (SITL:
        the one of tick k), or None once the horizon is flown."""
        if self.world is not None:
            t = k * self.frame_dt if self.fast else time.perf_counter() - self.t0_wall
            if t > self.t_end + 1e-9:
                return None
            w0 = time.perf_counter()
            self.world.advance(t)
            frame = (t, *self.world.mocap(t))
            self.world_s = time.perf_counter() - w0
            return [frame]
        got = self.mocap.next_poses(timeout=self.cfg.stale_mocap_s)
        frames = [(p.t - t0, p.x, p.z, p.theta) for p in got if p.t - t0 <= self.t_end]
        return frames or None

    def estimate(self, k: int, frames: list[tuple]) -> bool:
        """Each frame into the log and the estimator; False (and the flight ends) on a pose
        that is not finite or outside the safety box."""
        for t, x, z, th in frames:
            if not all(math.isfinite(v) for v in (x, z, th)):
                # its own reason, not "left the safety box at x = nan m"; the glider goes
                # neutral as on every abort, and the estimate never sees the bad pose
                self.log.aborted = f"mocap pose not finite at t = {t:.3f} s: " + _pose(x, z, th)
                self.log.fatal = True
                return False
            self.log.mocap.append((t, x, z, th))
            if k == 0 and self.world is not None:  # the launcher's nominal exit velocity
                self.est.seed(t, (x, z, th), self.x0[4:])
            else:
                self.est.update(t, x, z, th)
            box = self.cfg.safety_box
            if not (box[0] <= x <= box[1] and box[2] <= z <= box[3]):
                self.log.aborted = f"left the safety box at x = {x:.2f} m, z = {z:.2f} m"
                return False
        return True

    def observe(self, t: float, x_hat: np.ndarray) -> None:
        """Step the controller's vortex model with the observed motion (and record it)."""
        if self.nmpc.observe(t, x_hat) and self.record_wake:
            v = self.nmpc.vortex
            live = slice(0, 2 * v.disturbance_active.shape[1] + int(v.wake_count[0]))
            self.log.wake.append((t, v.vortices[0, :, live].copy(), v.disturbance_active[0].copy()))

    def settle_sensor(self) -> None:
        """SITL: the sensor's readings before launch reach the trigger through the link, as
        on hardware while the glider waits on the launcher (`_wait_for_launch`)."""
        readings = self.world.prelaunch_pressures()
        for t_k, p in readings:
            self.world.relay.send_pressure(p, t_k)
        # All of them, in real time too: the pty hands them over asynchronously, and the
        # launcher's wait has the time (it took 0 of 100 at once in half the flights).
        got = self.link.pressures(wait_for=len(readings), timeout=1.0)
        for (t, _), p in zip(readings, got, strict=False):
            self.log.pressure.append((t, p))
            self.trigger.update(t, p)
        self.link.take_reports()  # the launcher's: failsafe on, as no command was sent

    def heard_before_launch(self) -> None:
        """A ring the trigger heard on the launcher (at t < 0) enters the model at launch,
        where it has flown since (compensated); the first frame replans with it."""
        t_trig = self.trigger.fired_at
        if t_trig is None:
            return
        self.log.trigger_t = t_trig
        if self.condition == "compensated" and self.detected is not None:
            self.nmpc.inject_ring(self.detected.after(-t_trig), 0.0)
            self.log.injected_t, self.event = 0.0, "ring"

    def sense_ring(self, t: float) -> None:
        """Pressure sensor → trigger → the characterized ring enters the model (compensated);
        or, as an SITL diagnostic, the true ring when it is fired (oracle)."""
        world, log = self.world, self.log
        sent = 0
        if world is not None and t >= self.next_pressure:
            w0 = time.perf_counter()
            world.relay.send_pressure(world.pressure(), t)
            self.world_s += time.perf_counter() - w0
            self.next_pressure += 0.01
            sent = 1
        if world is None:
            _check_relay(self.link)
        for p in self.link.pressures(wait_for=sent if self.fast else 0):
            log.pressure.append((t, p))
            if self.trigger.update(t, p):
                log.trigger_t = t
                if self.condition == "compensated" and self.detected is not None:
                    self.nmpc.inject_ring(self.detected, t)
                    log.injected_t, self.event = t, "ring"
        log.relay += [(t, r.good, r.bad, r.failsafe) for r in self.link.take_reports()]
        if (
            self.condition == ORACLE
            and world.ring is not None
            and world.fired
            and not self.oracle_done
        ):
            self.nmpc.inject_ring(world.ring_now(t), t)
            self.oracle_done, log.injected_t, self.event = True, t, "ring"

    def replan(self, t: float, x_hat: np.ndarray) -> None:
        """Replan (`_replan`) until the planner fails; then fly on the policy already held."""
        if self.log.planner_fault is not None:  # it failed: no more replans
            return
        try:
            self._replan(t, x_hat)
        except PlannerError as err:
            self._planner_failed(t, str(err))
        except Exception as err:  # noqa: BLE001 - lock-step: the planner runs in this process
            if not self.fast:
                raise
            self._planner_failed(t, f"the planner failed: {error_line(err)}")

    def _planner_failed(self, t: float, reason: str) -> None:
        self.pending.clear()
        self.log.planner_fault = f"{reason} at t = {t:.3f} s"
        self.log.planner_fault_t = t
        self.log.fatal = True

    def _replan(self, t: float, x_hat: np.ndarray) -> None:
        """Take the replies that are due, then request a replan at 10 Hz, or at once when
        the ring entered the model (an event pre-empts the grid, and a replan in flight that
        does not know the ring is superseded)."""
        nmpc = self.nmpc
        event = self.event
        if event is not None:
            if self.fast:
                for item in self.pending:
                    nmpc.supersede(item[1], t)
                self.pending.clear()
            elif self.proc.busy is not None and self.proc.busy not in self.superseded:
                self.superseded.add(self.proc.busy)
                nmpc.supersede(self.proc.busy, t)
        # The replies due first: a request on this tick projects with, and warm-starts from,
        # the policy that takes effect now (before, request n was built on reply n − 2, and
        # in real time a reply waiting in the pipe cost its grid slot).
        if self.fast:
            for item in [p for p in self.pending if p[0] <= t + 1e-9]:
                self.pending.remove(item)
                nmpc.accept(item[2], item[0], item[1])
        elif self.proc is not None:
            for rid, reply in self.proc.poll():
                nmpc.accept(reply, t, rid)
        if t >= self.next_replan - 1e-9 or event is not None:  # 0.1 + 0.1 + 0.1 > 0.3
            if self.fast:
                self.req_id += 1
                req = nmpc.request(t, x_hat, self.req_id, event)
                reply = replan(
                    self.planner, req, self.cfg.replan_iterations, self.cfg.min_replan_steps
                )
                self.pending.append((t + self.cfg.planning_latency_s, self.req_id, reply))
                self._sent_request(t)
            elif self.proc.busy is None:
                self.req_id += 1
                self.proc.submit(nmpc.request(t, x_hat, self.req_id, event))
                self._sent_request(t)
            elif event is None:  # busy on the grid: this slot is skipped
                self.next_replan += 1.0 / self.cfg.replan_hz

    def _sent_request(self, t: float) -> None:
        """A request went out: the event is served and the 10 Hz grid restarts from now."""
        if self.event is not None:
            self.next_replan = t + 1.0 / self.cfg.replan_hz
            self.event = None
        else:
            self.next_replan += 1.0 / self.cfg.replan_hz

    def command(self, t: float, x_hat: np.ndarray) -> bool:
        """Integrate u = φ̇ into the elevator angle sent to the relay; record the frame.
        The integration runs over the measured interval since the previous frame (mocap at
        240 Hz with `rate_hz: 120` must not slew the elevator twice as fast as the servo can),
        capped at the stale-mocap limit. False (and the flight aborts) if u is not finite."""
        g, log = self.glider, self.log
        u = self.nmpc.command(t, x_hat)
        if not math.isfinite(u):
            log.aborted, log.fatal = f"elevator command not finite at t = {t:.3f} s", True
            return False
        dt = self.frame_dt if self.t_prev is None else t - self.t_prev
        dt = min(max(dt, 0.0), max(self.frame_dt, self.cfg.stale_mocap_s))
        self.t_prev = t
        phi_old = self.phi_cmd
        self.phi_cmd = float(np.clip(self.phi_cmd + u * dt, g.elevator_min, g.elevator_max))
        # what the servo will follow, d steps later (the controller's delay predictor)
        self.nmpc.record_sent(t, (self.phi_cmd - phi_old) / dt if dt > 0 else 0.0)
        self.link.send_elevator(self.phi_cmd)
        self.est.command(t, self.phi_cmd)
        if self.world is not None:
            # real time: the frame reaches the relay when written, after this tick's work
            # (less the simulated world's own: on hardware there is none)
            sent_t = t if self.fast else time.perf_counter() - self.t0_wall - self.world_s
            self.world.relay.pump(sent_t, expect=self.link.sent if self.fast else None)
        log.t.append(t)
        log.estimate.append(x_hat)
        log.reference.append(self.nmpc.reference(t))
        log.phi_cmd.append(self.phi_cmd)
        log.u.append(u)
        if self.world is not None:
            log.truth.append(self.world.truth_at(t).copy())
        return True

    def finish(self) -> None:
        """SITL: the truth at the end of the horizon closes the record of a flight that flew
        it (an aborted one ends where it was last recorded, as on hardware: flown on to the
        horizon with its last command, a glider that left the box at 1.5 m read 29 cm from
        the perch)."""
        log = self.log
        if self.world is not None and log.truth and log.aborted is None:
            self.world.advance(self.t_end)
            log.t.append(self.t_end)
            log.truth.append(self.world.truth_at(self.t_end).copy())
            log.estimate.append(log.estimate[-1])
            log.reference.append(log.reference[-1])
            log.phi_cmd.append(self.phi_cmd)
            log.u.append(0.0)


def _pose(x: float, z: float, th: float) -> str:
    return f"x = {x:.3g} m, z = {z:.3g} m, θ = {th:.3g} rad"


#: A relay silent this long has hung or lost its USB link (it sends a reading every 10 ms).
RELAY_SILENT_S = 0.2
#: Frames in a row with ẋ over the launch speed that start the flight: through the α-β-γ
#: tracker one mocap outlier of 4 cm (a marker swap) reads as 3.3 m/s for a frame.
LAUNCH_FRAMES = 3


def _check_relay(link: RelayLink) -> None:
    if (quiet := link.silent_for()) > RELAY_SILENT_S:
        raise HardwareError(
            f"serial port {link.config.port}: no frame from the relay for {quiet:.2f} s"
        )


def _wait_for_launch(
    mocap: MocapClient,
    est: StateEstimator,
    cfg: ControllerConfig,
    link: RelayLink,
    trigger: PressureTrigger,
    on_armed=None,
) -> tuple[float, list[tuple], list[tuple[float, float]]]:
    """Arm: track the glider on the launcher until ẋ exceeds the launch speed for
    `LAUNCH_FRAMES` frames in a row; the pressure readings meanwhile set the trigger's
    baseline (and may hear a ring fired early). Returns the time of the first of those
    frames (the launch, t = 0), those frames (t, x, z, θ) and the readings (t, p), all on
    the mocap's clock.

    It arms only once the relay has said it took CONFIG (`RelayLink.config_confirmed`).

    HardwareError for a pose that is not finite (a NaN ẋ would never exceed it: armed for
    ever), a pose outside the safety box (the flight would abort on its first frame, in the
    air), a relay gone silent, or one that does not take CONFIG."""
    first = None
    link.discard_input()  # the readings queued while the PC planned are stale
    mocap.discard_queued()  # and so are the poses
    readings: list[tuple[float, float]] = []
    launch: list[tuple] = []  # the frames in a row over the launch speed
    x0, x1, z0, z1 = cfg.safety_box
    configured = False
    while True:
        pose = mocap.next_pose(timeout=max(cfg.stale_mocap_s, 1.0))
        for p in link.pressures():
            trigger.update(pose.t, p)
            readings.append((pose.t, p))
        _check_relay(link)
        configured = configured or link.config_confirmed(link.take_reports())
        where = _pose(pose.x, pose.z, pose.theta)
        if not all(math.isfinite(v) for v in (pose.x, pose.z, pose.theta)):
            raise HardwareError(f"mocap pose not finite on the launcher: {where}")
        if not (x0 <= pose.x <= x1 and z0 <= pose.z <= z1):
            raise HardwareError(
                f"the glider is outside controller.safety_box {list(cfg.safety_box)} on the "
                f"launcher ({where}): widen it, or check that the mocap's origin is the mission's"
            )
        if first is None:
            if not configured:
                continue
            if on_armed is not None:
                on_armed(
                    f"armed: tracking the glider at {where}; launch it now (flight starts "
                    f"when ẋ > {cfg.launch_speed:g} m/s for {LAUNCH_FRAMES} frames)"
                )
            first = pose
            est.seed(pose.t, (pose.x, pose.z, pose.theta), np.zeros(3))
            continue
        est.update(pose.t, pose.x, pose.z, pose.theta)
        if est.state()[XDOT] <= cfg.launch_speed:
            launch.clear()
            continue
        launch.append((pose.t, pose.x, pose.z, pose.theta))
        if len(launch) >= LAUNCH_FRAMES:
            return launch[0][0], launch, readings


def _warm_up(sim, world: SimWorld | None) -> None:
    """Compile the control process's kernels before the clock starts (JIT takes ~1 s)."""
    x0 = np.asarray(sim.initial_state(np.zeros(7)).glider[0])
    sim.rollout(sim.initial_state(x0), kinematics=x0[None, None, :].copy())
    if world is not None:
        world.truth.rollout(world.state.copy(), np.zeros(1))
