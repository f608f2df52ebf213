"""Glider rigid-body dynamics against Drake's GliderPlant equations (independent NumPy)."""

import math

import numpy as np
import pytest

from vpm_taichi.glider import GliderParams
from vpm_taichi.model import VPMParams
from vpm_taichi.rollout import Simulator

GLIDER = GliderParams()


def drake_dynamics(xg, phidot, p: GliderParams):
    """ẍ, z̈, θ̈ of Drake's GliderPlant.m (l_w = 0), flat-plate wing and elevator."""
    x, z, th, phi, xd, zd, thd = xg
    xwd, zwd = xd, zd
    alpha_w = th - math.atan2(zwd, xwd)
    fw = p.air_density * p.wing_area * math.sin(alpha_w) * (xwd**2 + zwd**2)
    xed = (
        xd + p.tail_arm * thd * math.sin(th) + p.elevator_arm * (thd + phidot) * math.sin(th + phi)
    )
    zed = (
        zd - p.tail_arm * thd * math.cos(th) - p.elevator_arm * (thd + phidot) * math.cos(th + phi)
    )
    alpha_e = th + phi - math.atan2(zed, xed)
    fe = p.air_density * p.elevator_area * math.sin(alpha_e) * (zed**2 + xed**2)
    xdd = -(fw * math.sin(th) + fe * math.sin(th + phi)) / p.mass
    zdd = (fw * math.cos(th) + fe * math.cos(th + phi)) / p.mass - p.gravity
    thdd = -fe * (p.tail_arm * math.cos(phi) + p.elevator_arm) / p.inertia
    return np.array([xdd, zdd, thdd])


def _make(dt=1e-3, **glider):
    return Simulator(GliderParams(**glider), VPMParams(wing_model="flat_plate"), dt)


@pytest.mark.parametrize(
    "xg, u",
    [
        ([0, 0, 0.2, -0.3, 6.5, -0.4, 1.5], 2.0),
        ([1, 0.5, 0.9, 0.3, 3.0, -1.2, -4.0], -5.0),
        ([0, 0, -0.1, 0.0, 7.0, 0.0, 0.0], 0.0),
    ],
)
def test_accelerations_match_drake(xg, u):
    dt = 1e-4
    sim = _make(dt)
    xg = np.array(xg, float)
    res = sim.rollout(sim.initial_state(xg), np.array([u]))
    nxt = res.traj[0, 1]
    acc = (nxt[[4, 5, 6]] - xg[[4, 5, 6]]) / dt
    np.testing.assert_allclose(acc, drake_dynamics(xg, u, GLIDER), rtol=1e-9, atol=1e-9)
    # x, z advance with the step's mean velocity, θ with the new one, φ with the rate.
    mean_v = 0.5 * (xg[[4, 5]] + nxt[[4, 5]])
    np.testing.assert_allclose(nxt[[0, 1]], xg[[0, 1]] + dt * mean_v, atol=1e-12)
    assert nxt[2] == pytest.approx(xg[2] + dt * nxt[6], abs=1e-12)
    assert nxt[3] == pytest.approx(xg[3] + u * dt)


def test_elevator_rate_and_angle_limits():
    sim = _make(0.01)
    x0 = np.array([0, 0, 0, 0, 7.0, 0, 0])
    res = sim.rollout(sim.initial_state(x0), np.full(30, 100.0))
    phi = res.traj[0, :, 3]
    assert np.diff(phi).max() <= GLIDER.elevator_rate_max * 0.01 + 1e-12
    assert phi[1] == pytest.approx(GLIDER.elevator_rate_max * 0.01)
    assert phi.max() == pytest.approx(GLIDER.elevator_max)
    res = sim.rollout(sim.initial_state(x0), np.full(30, -100.0))
    assert res.traj[0, :, 3].min() == pytest.approx(GLIDER.elevator_min)


def test_falling_flat_reaches_the_terminal_velocity_of_a_plate():
    """From rest: the first step is free fall; then the flat wing (α = 90°) sinks at
    v_t = √(m g / (ρ S_w)) (elevator made negligible so nothing pitches)."""
    sim = _make(0.002, elevator_area=1e-12)
    res = sim.rollout(sim.initial_state(np.zeros(7)), np.zeros(2000))
    assert res.traj[0, 1, 5] == pytest.approx(-GLIDER.gravity * 0.002, rel=1e-12)
    v_t = math.sqrt(GLIDER.mass * GLIDER.gravity / (GLIDER.air_density * GLIDER.wing_area))
    assert res.traj[0, -1, 5] == pytest.approx(-v_t, rel=1e-6)
    assert np.abs(res.traj[0, :, [0, 2]]).max() < 1e-6  # falls straight, stays level


def test_wing_arm_moment_uses_the_true_lever_arm():
    """A wing aft of the CG (l_w > 0) with upward force pitches the nose down: θ̈ = -l_w F_w / I."""
    lw, dt = 0.05, 1e-4
    sim = Simulator(
        GliderParams(wing_arm=lw, elevator_area=1e-12), VPMParams(wing_model="flat_plate"), dt
    )
    xg = np.array([0, 0, 0.1, 0, 7.0, 0, 0])
    res = sim.rollout(sim.initial_state(xg), np.zeros(1))
    fw = np.linalg.norm(res.force[0, 0])
    thdd = (res.traj[0, 1, 6] - xg[6]) / dt
    assert thdd == pytest.approx(-lw * fw / GLIDER.inertia, rel=1e-6)
