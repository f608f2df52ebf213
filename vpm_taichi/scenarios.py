"""Open-loop runs of `vpm simulate`: a glider flight from the mission's initial state, or a
prescribed plate motion (impulsive start, pitch ramp), with an optional disturbance ring.

A run is split into a few kernel launches only where it must be: at the injection step of
the disturbance and at progress-report boundaries.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .glider import NX, THETA, THETADOT, XDOT, X
from .missions import DisturbanceSection, Mission
from .rollout import FeedbackLaw, RolloutResult, Simulator, concat


@dataclass
class Run:
    """One open-loop run of a single instance: its rollout over all steps and the injected Γ."""

    result: RolloutResult
    dt: float
    disturbance_gamma: float | None
    inject_step: int | None

    @property
    def times(self) -> np.ndarray:
        """Time at the start of each step [s], (T,)."""
        return np.arange(self.result.force.shape[1]) * self.dt


def elevator_rates(schedule: list[tuple[float, float]], steps: int, dt: float) -> np.ndarray:
    """Piecewise-constant u = φ̇ [rad/s] per step from [[t_start, rate], ...]; 0 before the first."""
    t = np.arange(steps) * dt
    u = np.zeros(steps)
    for start, rate in schedule:
        u[t >= start - 1e-12] = rate
    return u


def impulsive_start(speed: float, alpha: float, steps: int, dt: float) -> np.ndarray:
    """Plate at fixed pitch α moving at `speed` along +x from t = 0, (T, 7) glider states."""
    kin = np.zeros((steps, NX))
    kin[:, X] = speed * np.arange(steps) * dt
    kin[:, THETA] = alpha
    kin[:, XDOT] = speed
    return kin


def pitch_ramp(speed: float, rate: float, pitch_max: float, steps: int, dt: float) -> np.ndarray:
    """Level translation at `speed` while pitching up at `rate` [rad/s] to `pitch_max`, (T, 7)."""
    kin = impulsive_start(speed, 0.0, steps, dt)
    t = np.arange(steps) * dt
    kin[:, THETA] = np.minimum(rate * t, pitch_max)
    kin[:, THETADOT] = np.where(rate * t < pitch_max, rate, 0.0)
    return kin


def run(
    sim: Simulator,
    x0: np.ndarray,
    *,
    elevator_rate: np.ndarray | None = None,
    kinematics: np.ndarray | None = None,
    feedback: FeedbackLaw | None = None,
    disturbance: DisturbanceSection | None = None,
    record_wake: bool = True,
    chunk: int = 200,
    progress: Callable[[int], None] | None = None,
) -> Run:
    """Run one instance open loop (or under a feedback law added to `elevator_rate`);
    `progress(steps_done)` is called after each launch."""
    steps = len(kinematics) if kinematics is not None else len(elevator_rate)
    state = sim.initial_state(x0 if kinematics is None else kinematics[0])
    inject = None
    if disturbance is not None:
        inject = min(max(int(round(disturbance.inject_time / sim.dt)), 0), steps)
    cuts = sorted({0, steps, *range(0, steps, chunk), *([inject] if inject is not None else [])})
    parts, gamma = [], None
    for a, b in itertools.pairwise(cuts):
        if a == inject:  # a ring fired before the start enters where it has flown by then
            gamma = sim.inject(state, disturbance.ring().after(max(-disturbance.inject_time, 0.0)))
        sl = slice(a, b)
        parts.append(
            sim.rollout(
                state,
                None if elevator_rate is None else elevator_rate[sl],
                kinematics=None if kinematics is None else kinematics[sl],
                feedback=None if feedback is None else feedback.shifted(a),
                record_wake=record_wake,
            )
        )
        if progress is not None:
            progress(b)
    return Run(concat(parts), sim.dt, gamma, inject)


def simulator_for(mission: Mission) -> Simulator:
    """The simulator of a mission's glider, model and time step."""
    return Simulator(mission.glider.params(), mission.model.params(), mission.simulation.dt)
