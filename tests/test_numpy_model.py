"""The Taichi kernel against the plain NumPy reference of the same model (float64)."""

import math

import numpy as np
import pytest

from vpm_taichi import numpy_model
from vpm_taichi.glider import GliderParams
from vpm_taichi.model import Ring, VPMParams
from vpm_taichi.rollout import Simulator


def _flight(batch: int, steps: int, seed: int, pull: float = -4.0):
    """Launches around 7 m/s with a noisy pull-up: LEV shedding once α passes α_crit."""
    rng = np.random.default_rng(seed)
    x0 = np.tile([0.0, 0.0, 0.0, 0.0, 7.0, 0.0, 0.0], (batch, 1))
    x0[:, 4] += rng.uniform(-0.5, 0.5, batch)
    u = np.full((batch, steps), pull) + rng.normal(0.0, 1.0, (batch, steps))
    return x0, u


def _pair(sim, state, center, **ring):
    sim.inject(state, Ring(center, math.pi / 2, 0.28, 7.5, 0.03, **ring))


@pytest.mark.parametrize("merge_rule", ["weighted", "mean"])
def test_kernel_matches_numpy_reference_over_100_steps(merge_rule):
    """6 flights of 100 steps with LEV shedding, decay, merging and a disturbance pair agree
    to 1e-10, or, in a flight whose LEV cluster amplifies last-bit differences (summation
    order), to within 10× the reference's own drift when ẋ₀ is nudged by 1e-15 m/s. Δt =
    0.005 s: at 0.01 s more flights are that sensitive (see the next test). Values are
    compared relative to each flight's largest; the loads to 3e-9 (their backward
    difference over a sub-step of Δt/25 amplifies round-off)."""
    sim = Simulator(GliderParams(), VPMParams(max_wake=20, merge_rule=merge_rule), 0.005)
    x0, u = _flight(6, 100, seed=4)
    a, b, c = (sim.initial_state(x) for x in (x0, x0, x0 + [0, 0, 0, 0, 1e-15, 0, 0]))
    for s in (a, b, c):
        _pair(sim, s, (0.6, -0.3))
    got = sim.rollout(a, u)
    want = numpy_model.rollout(sim, b, u)
    nudged = numpy_model.rollout(sim, c, u)

    def per_flight(x, y):
        return np.abs(x - y).reshape(6, -1).max(axis=1)

    def tol(name):
        # Relative to the flight's largest value; the loads divide a circulation difference by
        # the sub-step (down to Δt/25 in the encounter), which scales their round-off up.
        rel = 3e-9 if name in ("force", "moment") else 1e-10
        scale = np.maximum(1.0, np.abs(getattr(want, name)).reshape(6, -1).max(axis=1))
        drift = per_flight(getattr(want, name), getattr(nudged, name))
        return np.maximum(rel * scale, 10 * drift)

    # Most are not sensitive (the pair's encounter, resolved in sub-steps, amplifies the last
    # bits to ~3e-11 at most).
    assert (per_flight(want.traj, nudged.traj) < 1e-10).sum() >= 4
    assert want.shed.any() and not want.shed.all()
    assert b.wake_count.min() == 20  # merging happened in every instance
    assert b.disturbance_active[:, 0].all() and (want.traj[:, -1, 0] > 0.6).all()  # flew by it
    for name in ("traj", "force", "moment", "alpha", "bound_circulation", "impulse"):
        diff = per_flight(getattr(got, name), getattr(want, name))
        assert (diff <= tol(name)).all(), (name, diff, tol(name))
    np.testing.assert_array_equal(got.shed, want.shed)
    np.testing.assert_array_equal(a.wake_count, b.wake_count)
    np.testing.assert_array_equal(a.disturbance_active, b.disturbance_active)
    live = np.arange(a.vortices.shape[2])[None, :] < (4 + a.wake_count)[:, None]
    for row in range(3):
        diff = np.where(live, np.abs(a.vortices[:, row] - b.vortices[:, row]), 0).max(axis=1)
        assert (diff <= tol("traj")).all(), (row, diff)
    assert (per_flight(a.gamma_bound, b.gamma_bound) <= tol("bound_circulation")).all()


def test_at_planner_step_kernel_differs_from_reference_only_by_roundoff_sensitivity():
    """At Δt = 0.01 s, with the paper's pair blowing on the wing, the reference perturbed by
    1e-15 m/s in ẋ₀ drifts from itself in 100 steps; the kernel stays within that envelope
    (10×). The kernel's Woodbury-corrected solve meets the reference's direct one. Compared
    over 60 steps: resolved in sub-steps, the encounter amplifies 1e-15 by ~1e12 in one
    flight, which reaches millimetres by step 90 (kernel and reference alike)."""
    sim = Simulator(GliderParams(), VPMParams(max_wake=30), 0.01)
    x0, u = _flight(6, 100, seed=4)
    states = [sim.initial_state(x) for x in (x0, x0 + [0, 0, 0, 0, 1e-15, 0, 0], x0)]
    for s in states:
        _pair(sim, s, (0.6, -0.3))
    base = numpy_model.rollout(sim, states[0], u)
    nudged = numpy_model.rollout(sim, states[1], u)
    kernel = sim.rollout(states[2], u)
    assert np.abs(base.force).max() > 5.0  # the pair's gust: the flight alone stays under 3 N
    envelope = np.abs(base.traj - nudged.traj)[:, :61].max()
    assert 1e-13 < envelope < 1e-4  # sensitive, yet far from diverged
    assert np.abs(kernel.traj - base.traj)[:, :61].max() < 10 * envelope


def test_kernel_matches_reference_for_prescribed_motion_and_flat_plate():
    sim = Simulator(GliderParams(), VPMParams(max_wake=40), 0.005)
    t = np.arange(50) * 0.005
    kin = np.zeros((50, 7))
    kin[:, 0], kin[:, 4] = 6.0 * t, 6.0
    kin[:, 2], kin[:, 6] = 3.0 * t, 3.0  # pitch ramp through α_crit
    got = sim.rollout(sim.initial_state(kin[0]), kinematics=kin)
    want = numpy_model.rollout(sim, sim.initial_state(kin[0]), kinematics=kin)
    assert want.shed.any()
    # To θ = 43° (LEVs from 20° on): past that the LEV cluster at the LE turns unstable and
    # last-bit differences grow ~10× a step (measured: 3e-12 N at step 48, 5e-7 N at 57).
    np.testing.assert_allclose(got.force, want.force, rtol=0, atol=1e-10)
    np.testing.assert_allclose(got.moment, want.moment, rtol=0, atol=1e-10)
    flat = sim.with_settings(wing_model="flat_plate")
    x0, u = _flight(3, 40, seed=5)
    got = flat.rollout(flat.initial_state(x0), u)
    want = numpy_model.rollout(flat, flat.initial_state(x0), u)
    np.testing.assert_allclose(got.traj, want.traj, rtol=0, atol=1e-12)
