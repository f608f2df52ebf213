"""The NMPC's clocks: which step a command acts at, which policy a replan projects with, and
where a ring enters the model."""

import math

import numpy as np
import pytest

from vpm_taichi.controller import NMPC, ControllerConfig, ReplanReply
from vpm_taichi.glider import NX, XDOT
from vpm_taichi.missions import load_mission
from vpm_taichi.model import Ring, pair_positions
from vpm_taichi.perching import Plan, delay_steps
from vpm_taichi.scenarios import simulator_for

N = 77


def _plan(u0: float, dt: float = 0.01) -> Plan:
    """A plan whose rows are told apart by their values: ū_k = u0 + k, x̄ moving at 7 m/s."""
    x = np.zeros((N + 1, NX))
    x[:, 0] = 7.0 * dt * np.arange(N + 1)
    x[:, XDOT] = 7.0
    A = np.repeat(np.eye(NX)[None], N, 0)
    B = np.zeros((N, NX, 1))
    u = u0 + np.arange(N, dtype=float)
    return Plan(dt, x, u, np.zeros((N, NX)), np.zeros(N), [], {}, A=A, B=B, warm_start=u + 1000)


def _nmpc(latency: float = 0.03) -> NMPC:
    sim = simulator_for(load_mission("perch.yaml"))
    cfg = ControllerConfig(link_latency_s=latency)
    return NMPC(sim, cfg, _plan(100.0), N, _plan(100.0).x_nominal[0], 13.0)


def _observe_until(nmpc: NMPC, t_end: float) -> float:
    t = 0.0
    while t <= t_end + 1e-12:
        nmpc.observe(t, nmpc.policy.plan.x_nominal[0] + np.r_[7.0 * t, np.zeros(NX - 1)])
        t += 1 / 120
    return t - 1 / 120


@pytest.mark.parametrize("latency", [0.015, 0.025, 0.03, 0.035, 0.05])
def test_a_command_is_computed_for_the_step_it_acts_at(latency):
    """The delay predictor's step is the one the servo model acts the command at (it used
    floor(t/Δt) + round(L/Δt): a step off for a third of the frames at 30 ms)."""
    nmpc = _nmpc(latency)
    for k in range(1, 40):
        t = k / 120
        nmpc.observe(t, nmpc.policy.plan.x_nominal[0])
        j, _ = nmpc.predict(t, nmpc.policy.plan.x_nominal[0])
        nmpc.record_sent(t, float(k))
        assert nmpc.actuated_rate(j) == k and nmpc.actuated_rate(j - 1) != k


def test_the_delay_counts_the_steps_already_commanded_at_a_steps_start():
    for latency, dt, d in [(0.03, 0.01, 3), (0.035, 0.01, 3), (0.015, 0.01, 1), (0.0, 0.01, 0)]:
        nmpc = _nmpc(latency)
        nmpc.record_sent(0.5, 1.0)  # sent exactly at a step's start (step 50)
        assert delay_steps(latency, dt) == d
        assert [nmpc.actuated_rate(50 + i) for i in range(d + 1)] == [0.0] * d + [1.0]


def test_a_reply_taken_before_its_start_does_not_act_before_it_in_the_next_request():
    """In real time a reply often arrives before its start step; a request between the two
    must project with the old policy up to that step and keep the new warm start aligned
    (it took the new policy's first row at the request's step and a mean shifted by a
    negative count: the last input repeated)."""
    nmpc = _nmpc()
    _observe_until(nmpc, 0.2)
    req = nmpc.request(0.2, nmpc.policy.plan.x_nominal[0], 1)
    assert req.start_step == 30
    new = _plan(200.0)
    reply = ReplanReply(1, 30, new, np.zeros((11, NX)), new.warm_start.copy(), 0.05)
    assert nmpc.accept(reply, 0.25, 1)
    t = _observe_until(nmpc, 0.26)
    step = nmpc.model_step
    assert step < 30
    later = nmpc.request(t, nmpc.policy.plan.x_nominal[0], 2)
    before = 30 - step
    np.testing.assert_array_equal(later.law.u_ref[:before], 100.0 + np.arange(step, 30))
    np.testing.assert_array_equal(
        later.law.u_ref[before:], 200.0 + np.arange(len(later.law.u_ref) - before)
    )
    skip = later.start_step - step  # what the planner drops (`replan`)
    np.testing.assert_array_equal(
        later.mean[skip : skip + 3], new.warm_start[later.start_step - 30 :][:3]
    )
    assert len(later.mean) == N - step


def test_the_ring_enters_the_model_where_it_was_at_the_models_step():
    """The model's state is at its step's time, up to a step before the frame that heard
    the ring: the ring goes in moved back along its path by the difference."""
    nmpc = _nmpc()
    t = _observe_until(nmpc, 0.259)
    t_model = nmpc.model_step * nmpc.dt
    assert t - t_model > 1e-3
    ring = Ring((3.0, -0.4), math.pi, 0.28, 7.5, 0.021, "kelvin_ring")
    nmpc.inject_ring(ring, t)
    back = ring.after(t_model - t)
    want = np.array(pair_positions(back.center, back.direction, back.separation)).T
    got = nmpc.vortex.vortices[0, :2, :2]
    np.testing.assert_allclose(got, want, atol=1e-9)
