"""State estimation for the NMPC: the glider state x_g = [x, z, θ, φ, ẋ, ż, θ̇] from mocap poses.

x, z, θ and their rates come from a fading-memory α-β-γ (constant-acceleration) filter per
axis on the stamped poses — the perch's accelerations (θ̈ ~ 100 rad/s²) make an α-β filter's
rate lag several rad/s — and φ is not
measured: it is the commanded elevator passed through the servo model (link latency, then a
rate limit), as the relay and servo would move it.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from .glider import NX, PHI


class AlphaBetaGamma:
    """Fading-memory polynomial tracker with discount θ ∈ (0, 1): α = 1 − θ³,
    β = 1.5 (1 − θ)² (1 + θ), γ = 0.5 (1 − θ)³; no steady lag under constant acceleration.

    The rate gains β/Δt and 2γ/Δt² take Δt no shorter than `min_interval` [s]: poses are
    stamped on arrival, and two that arrive together after a network or GIL stall (0.3 ms
    apart, the first 8 ms late) would otherwise put ~550 m/s into the velocity."""

    def __init__(self, discount: float, min_interval: float = 0.0) -> None:
        self.min_interval = min_interval
        th = discount
        self.alpha = 1.0 - th**3
        self.beta = 1.5 * (1.0 - th) ** 2 * (1.0 + th)
        self.gamma = 0.5 * (1.0 - th) ** 3
        self.x: float | None = None
        self.v = 0.0
        self.a = 0.0
        self.t = 0.0

    def update(self, t: float, z: float) -> None:
        if self.x is None:
            self.x, self.t = z, t
            return
        dt = t - self.t
        if dt <= 0:
            return
        x = self.x + self.v * dt + 0.5 * self.a * dt * dt
        v = self.v + self.a * dt
        r = z - x
        h = max(dt, self.min_interval)
        self.x = x + self.alpha * r
        self.v = v + self.beta / h * r
        self.a += 2.0 * self.gamma / (h * h) * r
        self.t = t


class ServoModel:
    """φ of a servo that follows the command `latency` [s] late at most `rate` [rad/s]."""

    def __init__(self, rate: float, latency: float, phi0: float = 0.0) -> None:
        self.rate, self.latency = rate, latency
        self.phi = phi0
        self.t: float | None = None
        self.commands: deque[tuple[float, float]] = deque([(-math.inf, phi0)])

    def command(self, t: float, phi_cmd: float) -> None:
        self.commands.append((t, phi_cmd))

    def shift_clock(self, dt: float) -> None:
        if self.t is not None:
            self.t += dt
        self.commands = deque((t + dt, phi) for t, phi in self.commands)

    def advance(self, t: float) -> float:
        """Move over (self.t, t], switching targets exactly when each command takes effect."""
        if self.t is None:
            self.t = t
        while True:
            switch = self.commands[1][0] + self.latency if len(self.commands) > 1 else math.inf
            end = min(t, switch)
            step = self.rate * max(end - self.t, 0.0)
            self.phi += min(max(self.commands[0][1] - self.phi, -step), step)
            self.t = max(self.t, end)
            if switch > t:
                return self.phi
            self.commands.popleft()


class StateEstimator:
    def __init__(
        self,
        discount: float,
        servo_rate: float,
        link_latency: float,
        phi0: float = 0.0,
        mocap_latency: float = 0.0,
        min_interval: float = 0.0,
    ) -> None:
        self.axes = [AlphaBetaGamma(discount, min_interval) for _ in range(3)]
        self.mocap_latency = mocap_latency
        self.servo = ServoModel(servo_rate, link_latency, phi0)
        self.t: float | None = None

    def seed(self, t: float, pose: tuple[float, float, float], velocity: np.ndarray) -> None:
        """Start from a known state (e.g. the launcher's exit velocity)."""
        for ax, z, v in zip(self.axes, pose, velocity, strict=True):
            ax.x, ax.v, ax.a, ax.t = z, float(v), 0.0, t
        self.t = t

    def update(self, t: float, x: float, z: float, theta: float) -> None:
        for ax, meas in zip(self.axes, (x, z, theta), strict=True):
            ax.update(t, meas)
        self.servo.advance(t)
        self.t = t

    def command(self, t: float, phi_cmd: float) -> None:
        self.servo.command(t, phi_cmd)

    def shift_clock(self, dt: float) -> None:
        """Move every stamp by dt [s]: the estimate tracked on the launcher's clock carries
        on with the flight's (t = 0 at launch), whose poses would otherwise all look older
        than the last one and be ignored."""
        for ax in self.axes:
            ax.t += dt
        self.servo.shift_clock(dt)
        if self.t is not None:
            self.t += dt

    def state(self) -> np.ndarray:
        """x_g now: the tracked pose extrapolated over the mocap latency."""
        lag = self.mocap_latency
        out = np.zeros(NX)
        out[:3] = [ax.x + ax.v * lag + 0.5 * ax.a * lag * lag for ax in self.axes]
        out[PHI] = self.servo.phi
        out[4:] = [ax.v + ax.a * lag for ax in self.axes]
        return out
