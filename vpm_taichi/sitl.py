"""Software in the loop (`backend: sim`): the world the same controller flies in.

The glider is its own VPM instance (finer Δt than the controller's), launched with random
variation; the ring is fired by a simulated operator at the nominal time ± jitter; mocap
delivers the truth pose at 120 Hz with noise and latency; the serial link carries the real
protocol bytes over a pty to a simulated relay, which applies the link latency, the 100 ms
failsafe and the servo's rate limit; the pressure sensor reads the stagnation pressure of
the flow at its position.
"""

from __future__ import annotations

import bisect
import math
import os
import select
import threading
import time
import tty
from dataclasses import dataclass, replace

import numpy as np

from . import numpy_model
from .glider import PHI, THETA, THETADOT, XDOT, ZDOT, GliderParams, X, Z
from .hardware import ElevatorCalibration
from .model import Ring, VPMParams, pair_positions, ring_pair
from .protocol import (
    CHANNELS,
    CONFIG,
    FrameDecoder,
    ProtocolError,
    encode_pressure,
    encode_status,
)
from .rollout import BatchState, Simulator


@dataclass(frozen=True)
class WorldConfig:
    """The simulated world's imperfections (mission section `sitl:`): the truth's Δt [s] and
    N_w,max (None: the model's), the launch variation σ per state, mocap noise [m, rad] and
    latency [s], the link latency [s], the operator's firing jitter [s] and the pressure
    sensor's noise [Pa]."""

    truth_dt: float = 0.005
    truth_max_wake_particles: int | None = None
    launch_std: tuple[float, ...] = (0.02, 0.02, 0.02, 0.0, 0.15, 0.1, 0.1)
    mocap_noise_m: float = 5e-4
    mocap_noise_rad: float = 3e-3
    mocap_latency_s: float = 0.008
    link_latency_s: float = 0.03
    operator_jitter_s: float = 0.05
    pressure_noise_pa: float = 1.0


@dataclass(frozen=True)
class RingCannon:
    """The ring the operator fires at `inject_time` [s] (nominal), and the pressure sensor in
    its path at `sensor_position` [m], its outward normal along `sensor_facing` [rad]."""

    ring: Ring
    inject_time: float
    sensor_position: tuple[float, float]
    sensor_facing: float


@dataclass(frozen=True)
class WorldSetup:
    """What the simulated world is built from (`Mission.world_setup`)."""

    glider: GliderParams
    vpm: VPMParams
    config: WorldConfig
    launch_state: tuple[float, ...]  # the nominal launch, x_g0
    calibration: ElevatorCalibration
    elevator_channel: int
    cannon: RingCannon | None = None


FAILSAFE_S = 0.1  # the relay holds neutral this long after the last valid frame
STATUS_EVERY = 10  # a STATUS frame after every 10th pressure reading (100 Hz): every 100 ms


class SimRelay:
    """The relay at the master side of a pty: what the controller's serial port talks to."""

    def __init__(self, calibration: ElevatorCalibration, latency: float, channel: int) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo of what we write before the port is opened
        self.path = os.ttyname(self.slave)
        os.set_blocking(self.master, False)
        self.calibration, self.latency, self.channel = calibration, latency, channel
        self.decoder = FrameDecoder()
        self.act_t: list[float] = []  # when each frame's elevator pulse acts [s], ascending
        self.act_us: list[int] = []  # that pulse [µs]
        self.frames = 0
        self.readings = 0  # PRESSURE frames sent
        self.last_seq: int | None = None
        self.seq = 0
        self.configured = False  # a CONFIG frame read (its STATUS says so, as firmware 3's)
        self._closed = threading.Event()

    def announce(self, period: float = 0.05, timeout: float = 10.0) -> None:
        """Print READY until the controller answers (pyserial flushes input on open, and a
        Nano prints READY after the reset that the open causes). The link answers READY with
        its CONFIG frame: once bytes wait here, stop (they are `pump`'s to read). Printing on
        until the first command piled READY lines into the pty while the PC was busy, and the
        pre-launch readings then found it full."""

        def repeat():
            deadline = time.monotonic() + timeout
            while not self.frames and not self._closed.is_set() and time.monotonic() < deadline:
                try:
                    if select.select([self.master], [], [], 0)[0]:
                        return
                    os.write(self.master, b"READY vpm-relay sim\r\n")
                except (OSError, ValueError):  # closed meanwhile
                    return
                time.sleep(period)

        threading.Thread(target=repeat, daemon=True).start()

    def pump(self, t: float, expect: int | None = None, timeout: float = 0.05) -> None:
        """Take the frames the controller wrote; each acts `latency` later. With `expect`,
        wait (up to `timeout`) until that many frames have arrived in all (lock-step)."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                data = os.read(self.master, 4096)
            except BlockingIOError:
                data = b""
            if not data:
                if expect is None or self.frames >= expect or time.monotonic() > deadline:
                    return
                time.sleep(0.0002)
                continue
            for f in self.decoder.feed(data):
                self.configured = self.configured or f.kind == CONFIG
                if f.kind != CHANNELS or f.seq == self.last_seq:  # resent after a timeout
                    continue
                self.last_seq = f.seq
                try:
                    pulses = f.channels()
                except ProtocolError:
                    continue  # as the firmware: only a frame with channels acts
                if len(pulses) >= self.channel:
                    self.act_t.append(t + self.latency)
                    self.act_us.append(pulses[self.channel - 1])
                self.frames += 1

    def target(self, t: float) -> float:
        """Elevator target φ at time t; neutral before the first frame and 100 ms after the
        last one that acted (failsafe)."""
        i = bisect.bisect_right(self.act_t, t)
        if i == 0 or t - self.act_t[i - 1] > FAILSAFE_S:
            return self.calibration.angle(self.calibration.neutral_us)
        return self.calibration.angle(self.act_us[i - 1])

    def servo(
        self, phi: float, t0: float, t1: float, rate_max: float, limits: tuple[float, float]
    ) -> float:
        """The servo's angle at t1 from φ at t0: towards the target at up to `rate_max`,
        within the elevator's `limits` (a pulse rounded to whole µs may ask ~1 mrad past
        them), the target changing within the interval where a frame acts or the failsafe
        takes over (a truth step is longer than the gap between frames)."""
        t = t0
        while t < t1:
            i = bisect.bisect_right(self.act_t, t)
            nxt = t1
            if i < len(self.act_t):
                nxt = min(nxt, self.act_t[i])
            if i > 0 and self.act_t[i - 1] + FAILSAFE_S > t:
                nxt = min(nxt, self.act_t[i - 1] + FAILSAFE_S)
            reach = rate_max * (nxt - t)
            goal = min(max(self.target(0.5 * (t + nxt)), limits[0]), limits[1])
            phi += min(max(goal - phi, -reach), reach)
            t = nxt
        return phi

    def send_pressure(self, pascal: float, t: float) -> None:
        """A PRESSURE frame, read at t; every `STATUS_EVERY`th is followed by a STATUS frame,
        as the firmware reports every 100 ms (written after the reading, in one write, so a
        lock-step wait for the reading never returns with the report alone)."""
        data = encode_pressure(pascal, self.seq)
        self.seq = (self.seq + 1) & 0xFF
        self.readings += 1
        if self.readings % STATUS_EVERY == 0:
            last = self.act_t[-1] - self.latency if self.act_t else None  # received then
            failsafe = last is None or last > t or t - last > FAILSAFE_S
            data += encode_status(
                self.frames, self.decoder.corrupted, failsafe, self.seq, self.configured
            )
            self.seq = (self.seq + 1) & 0xFF
        os.write(self.master, data)

    def close(self) -> None:
        self._closed.set()
        os.close(self.master)
        os.close(self.slave)


PRELAUNCH_READINGS = 100  # 1 s at 100 Hz: the trigger's baseline is set before launch


def ring_velocity(ring: Ring, point: tuple[float, float], wake_core: float) -> np.ndarray:
    """The velocity (2,) the ring's planar pair induces at `point`, alone (regularized)."""
    core = wake_core if ring.core_radius is None else ring.core_radius
    gamma = ring_pair(ring.model, ring.cut, ring.speed, ring.separation, core)[0]
    plus, minus = pair_positions(ring.center, ring.direction, ring.separation)
    vort = np.array([[[plus[0], minus[0]], [plus[1], minus[1]], [gamma, -gamma],
                      [core**4, core**4]]])  # fmt: skip
    return numpy_model.free_velocity(np.array([[point]], float), vort)[0, 0]


@dataclass
class RingShot:
    """The ring the simulated operator fires at `t_fire` [s]."""

    t_fire: float
    ring: Ring


def truth_simulator(setup: WorldSetup) -> Simulator:
    """The truth's VPM: the model's settings at `truth_dt`, its own N_w,max if set."""
    n_w = setup.config.truth_max_wake_particles
    vpm = setup.vpm if n_w is None else replace(setup.vpm, max_wake=n_w)
    return Simulator(setup.glider, vpm, setup.config.truth_dt)


class SimWorld:
    def __init__(self, setup: WorldSetup, rng: np.random.Generator, disturbed: bool) -> None:
        self.setup = setup
        g, s = setup.glider, setup.config
        self.truth = truth_simulator(setup)
        # One stream per kind of draw, so that a condition without a ring (undisturbed)
        # shares the launch, mocap and pressure draws of the disturbed ones on its seed, and
        # the flight's draws do not depend on how many pre-launch readings were taken.
        # (Children by their keys, not `spawn`, which counts the calls: a second world from
        # the same generator would draw other values.)
        seq = rng.bit_generator.seed_seq
        launch, operator, self._mocap_rng, self._pressure_rng, self._prelaunch_rng = (
            np.random.default_rng(
                np.random.SeedSequence(
                    seq.entropy, spawn_key=(*seq.spawn_key, i), pool_size=seq.pool_size
                )
            )
            for i in range(5)
        )
        self.x0 = np.asarray(setup.launch_state, float) + launch.normal(0.0, 1.0, 7) * np.asarray(
            s.launch_std
        )
        self.state = self.truth.initial_state(self.x0)
        self.t = 0.0
        self.rate_max = g.elevator_rate_max
        self.limits = (g.elevator_min, g.elevator_max)
        # the last step taken: its start, the state before it, how many frames it knew
        self._taken: tuple[float, BatchState, int] | None = None
        self.history = [(0.0, self.state.glider[0].copy())]
        self.history_t = [0.0]
        self.relay = SimRelay(setup.calibration, s.link_latency_s, setup.elevator_channel)
        c = setup.cannon
        self.ring = None
        if disturbed and c is not None:
            t_fire = c.inject_time + operator.normal(0.0, s.operator_jitter_s)
            self.ring = RingShot(t_fire, c.ring)
        self.fired = False
        if self.ring is not None and self.ring.t_fire <= 0.0:  # fired before launch
            self.truth.inject(self.state, self.ring_now(0.0))
            self.fired = True

    def prelaunch_pressures(self, n: int = PRELAUNCH_READINGS) -> list[tuple[float, float]]:
        """The pressure sensor's last `n` readings (t [s], Pa) before launch, at 100 Hz: the
        still air's noise, and the ring's flow once it is fired before launch (the ring alone:
        the glider waits on its launcher)."""
        c, noise_pa = self.setup.cannon, self.setup.config.pressure_noise_pa
        out = []
        for k, noise in enumerate(self._prelaunch_rng.normal(0.0, noise_pa, n)):
            t = 0.01 * (k - n)
            p = 0.0
            if self.ring is not None and t >= self.ring.t_fire:
                ring = self.ring.ring.after(t - self.ring.t_fire)
                u = ring_velocity(ring, c.sensor_position, self.truth.layout.core_radius)
                p = self._stagnation(u, c.sensor_facing)
            out.append((t, float(p + noise)))
        return out

    def ring_now(self, t: float) -> Ring | None:
        """The fired ring where it is at time t (as it flies free), or None before it fires."""
        if self.ring is None or t < self.ring.t_fire:
            return None
        return self.ring.ring.after(t - self.ring.t_fire)

    def advance(self, t_to: float) -> None:
        """Step the truth glider until its time covers t_to (poses are interpolated within a
        step); over each step the elevator moves as the servo does (`SimRelay.servo`)."""
        self._retake_overtaken_step()
        while self.t < t_to - 1e-9:
            if self.ring is not None and not self.fired and self.t >= self.ring.t_fire:
                # where it has flown since it was fired (within this step, or before launch)
                self.truth.inject(self.state, self.ring_now(self.t))
                self.fired = True
            self._taken = (self.t, self.state.copy(), len(self.relay.act_t))
            self._step()

    def _step(self) -> None:
        dt = self.truth.dt
        phi = float(self.state.glider[0, PHI])
        u = (self.relay.servo(phi, self.t, self.t + dt, self.rate_max, self.limits) - phi) / dt
        self.truth.rollout(self.state, np.array([u]))
        self.t += dt
        self.history.append((self.t, self.state.glider[0].copy()))
        self.history_t.append(self.t)

    def _retake_overtaken_step(self) -> None:
        """A frame written after the last step was taken that acts within it (a link faster
        than a truth step, as in the ideal world): take that step again, with the frame."""
        if self._taken is None:
            return
        t0, before, known = self._taken
        if not any(ta < self.t for ta in self.relay.act_t[known:]):
            return
        self.history.pop()
        self.history_t.pop()
        self.t, self.state = t0, before.copy()
        self._taken = (t0, before, len(self.relay.act_t))
        self._step()

    def truth_at(self, t: float) -> np.ndarray:
        """Truth glider state at time t (linear between truth steps; before launch, on the
        launcher's rail at the launch velocity)."""
        self._retake_overtaken_step()
        i = int(np.searchsorted(self.history_t, t))
        if i <= 0:
            x = self.history[0][1].copy()
            x[[X, Z, THETA]] += (t - self.history_t[0]) * x[[XDOT, ZDOT, THETADOT]]
            return x
        if i >= len(self.history_t):
            return self.history[-1][1]
        (t0, a), (t1, b) = self.history[i - 1], self.history[i]
        w = (t - t0) / (t1 - t0)
        return a + w * (b - a)

    def mocap(self, t: float) -> tuple[float, float, float]:
        """The pose mocap reports at t: the truth `latency` earlier, with noise."""
        s = self.setup.config
        x = self.truth_at(t - s.mocap_latency_s)
        n = self._mocap_rng.normal(0.0, 1.0, 3) * [
            s.mocap_noise_m,
            s.mocap_noise_m,
            s.mocap_noise_rad,
        ]
        return float(x[X] + n[0]), float(x[Z] + n[1]), float(x[THETA] + n[2])

    def pressure(self) -> float:
        """The pressure sensor's reading [Pa] (at the cannon's sensor position)."""
        c = self.setup.cannon
        if c is None:
            return float(self._pressure_rng.normal(0.0, self.setup.config.pressure_noise_pa))
        return self.pressure_at(c.sensor_position, c.sensor_facing)

    def pressure_at(self, position: tuple[float, float], facing: float) -> float:
        """Stagnation pressure ½ρ max(0, −u·n)² of the free-vortex flow at a sensor at
        `position` whose outward normal is along `facing` [rad], with its noise [Pa]."""
        p = np.array([[position]], self.state.vortices.dtype)
        u = numpy_model.free_velocity(p, self.state.vortices)[0, 0]
        noise = self._pressure_rng.normal(0.0, self.setup.config.pressure_noise_pa)
        return float(self._stagnation(u, facing) + noise)

    def _stagnation(self, u: np.ndarray, facing: float) -> float:
        """½ρ max(0, −u·n)² [Pa]: the flow u blowing into a sensor whose normal is `facing`."""
        towards = -(u[0] * math.cos(facing) + u[1] * math.sin(facing))
        return 0.5 * self.setup.glider.air_density * max(towards, 0.0) ** 2

    def close(self) -> None:
        self.relay.close()


def fly_open_loop(
    setup: WorldSetup, u: np.ndarray, dt: float, fire_time: float | None
) -> np.ndarray:
    """The truth glider (no noise, latencies or jitter) flown open loop under the rates u (T,)
    held over steps of `dt`, the cannon's ring fired at `fire_time` [s] (None: not fired);
    returns the final x_g."""
    truth_dt = setup.config.truth_dt
    sim = truth_simulator(setup)
    u = np.asarray(u, float)
    # Each truth step takes the rate held at its midpoint, over the plan's whole duration
    # (a truth_dt that does not divide dt must not stretch or shrink the flight).
    n = max(1, int(round(len(u) * dt / truth_dt)))
    held = np.minimum(((np.arange(n) + 0.5) * truth_dt / dt).astype(int), len(u) - 1)
    rates = u[held][None, :]
    state = sim.initial_state(np.asarray(setup.launch_state, float))
    if fire_time is not None and setup.cannon is not None:
        k = min(max(int(math.ceil(fire_time / truth_dt - 1e-9)), 0), rates.shape[1])
        if k > 0:
            sim.rollout(state, rates[:, :k])
        sim.inject(state, setup.cannon.ring.after(k * truth_dt - fire_time))
        rates = rates[:, k:]
    sim.rollout(state, rates)
    return state.glider[0].copy()


CHARACTERIZATION_BASELINE_M = 2.0  # paper §V-A: two sensors about 2 m apart


def pair_circulation_from_peak(
    peak_pa: float, rho: float, separation: float, core_radius: float
) -> float:
    """Γ of a planar pair (separation d, core a, the model's regularized kernel) whose centre
    blows u_c = √(2 p_peak/ρ) through a sensor facing it: u_c = Γ h/(π √(a⁴ + h⁴)), h = d/2."""
    u_c = math.sqrt(2.0 * max(peak_pa, 0.0) / rho)
    h = separation / 2.0
    return math.pi * u_c * math.sqrt(core_radius**4 + h**4) / h


def _crossing(t0: float, p0: float, t1: float, p1: float, level: float) -> float:
    """When the readings (t0, p0) → (t1, p1) crossed `level` (linear between them)."""
    return t1 if p1 == p0 else t0 + (level - p0) / (p1 - p0) * (t1 - t0)


#: Longest a characterization shot may simulate past the sensors [s].
MAX_CHARACTERIZATION_S = 10.0


def characterize_ring(
    setup: WorldSetup,
    trigger_pa: float,
    trigger_tau_s: float,
    shots: int = 5,
    seed: int = 0,
    baseline_m: float = CHARACTERIZATION_BASELINE_M,
) -> dict:
    """The offline characterization of paper §V-A, in the simulated world, with the glider
    left on its launcher (100 m away: its flow does not reach the sensors). Each shot: the
    trigger sensor and a second one `baseline_m` further along the ring's path, read at
    100 Hz with noise; the speed is the baseline over the time between their threshold
    crossings (interpolated between readings); the offset is where the pair's centre was
    relative to the trigger sensor when it fired; Γ follows from the trigger sensor's peak
    reading (`pair_circulation_from_peak`, the cutout's separation and the mission's core).
    Returns the mean and spread of each over the shots."""
    from .hardware import PressureTrigger

    c = setup.cannon
    if c is None:
        raise ValueError("the mission has no disturbance to characterize")
    away = np.asarray(setup.launch_state, float)
    away[X] -= 100.0
    # the bench fires after the sensors' baselines are set, whatever the flights' fire time
    bench = replace(setup, launch_state=tuple(away), cannon=replace(c, inject_time=0.2))
    e = np.array([math.cos(c.ring.direction), math.sin(c.ring.direction)])
    first = np.asarray(c.sensor_position, float)
    sensors = [first, first + baseline_m * e]
    rho, dt = setup.glider.air_density, 0.01
    passes = (baseline_m + 3.0 * c.ring.separation) / c.ring.speed
    if passes > MAX_CHARACTERIZATION_S:  # a slow ring ran for minutes with no output
        raise ValueError(
            f"disturbance.speed {c.ring.speed:g} m/s: the ring would take {passes:.3g} s to pass "
            f"the sensors (at most {MAX_CHARACTERIZATION_S:g} s a shot)"
        )
    core = c.ring.core_radius if c.ring.core_radius is not None else setup.vpm.core_radius
    speeds, offsets, gammas = [], [], []
    early = 0  # shots where a sensor's trigger fired before the ring (on the noise)
    for i in range(shots):
        world = SimWorld(bench, np.random.default_rng(seed + i), disturbed=True)
        trigs = [PressureTrigger(trigger_pa, trigger_tau_s) for _ in sensors]
        for trig in trigs:
            for t_k, p in world.prelaunch_pressures():
                trig.update(t_k, p)
        crossed: list[float | None] = [None, None]
        last: list[tuple[float, float] | None] = [None, None]
        readings: list[tuple[float, float]] = []  # the trigger sensor's
        offset = None
        t = 0.0
        end = world.ring.t_fire + (baseline_m + 3.0 * c.ring.separation) / c.ring.speed
        while t < end:
            world.advance(t)
            for j, pos in enumerate(sensors):
                p = world.pressure_at(tuple(pos), c.sensor_facing)
                base = trigs[j].baseline
                if trigs[j].update(t, p) and last[j] is not None:
                    crossed[j] = _crossing(*last[j], t, p, base + trigger_pa)
                    if j == 0:
                        offset = world.state.vortices[0, :2, :2].mean(axis=1) - sensors[0]
                last[j] = (t, p)
                if j == 0:
                    readings.append((t, p))
            t += dt
        world.close()
        if any(tr.fired_at is not None and tr.fired_at < world.ring.t_fire for tr in trigs):
            early += 1
        if offset is None or crossed[1] is None:
            continue
        offsets.append(offset)
        speeds.append(baseline_m / (crossed[1] - crossed[0]))
        gammas.append(pair_circulation_from_peak(_peak(readings), rho, c.ring.separation, core))
    if not offsets:
        if early:
            raise ValueError(
                f"the trigger fired on the pressure noise before the ring in {early} of {shots} "
                "shots: raise controller.trigger_threshold_pa or lower sitl.pressure_noise_pa"
            )
        raise ValueError("the simulated sensors never triggered: check the sensor position")
    arr = np.array(offsets)
    return {
        "offset_from_sensor": arr.mean(axis=0).tolist(),
        "std": arr.std(axis=0).tolist(),
        "speed": float(np.mean(speeds)),
        "speed_std": float(np.std(speeds)),
        "circulation": float(np.mean(gammas)),
        "circulation_std": float(np.std(gammas)),
        "baseline_m": baseline_m,
        "shots": len(arr),
        "dropped": shots - len(arr),  # a sensor did not trigger on the ring, or fired early
    }


def _peak(readings: list[tuple[float, float]]) -> float:
    """The peak of sampled readings, refined by the parabola through the top three."""
    p = np.array([r[1] for r in readings])
    k = int(np.argmax(p))
    if 0 < k < len(p) - 1:
        a, b, c = p[k - 1], p[k], p[k + 1]
        den = a - 2.0 * b + c
        if den < 0:
            return float(b - 0.125 * (a - c) ** 2 / den)
    return float(p[k])
