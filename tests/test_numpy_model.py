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
    nudges = np.zeros((3, 7))
    nudges[[0, 1, 2], [4, 5, 6]] = 1e-15  # ẋ₀, ż₀, θ̇₀
    a, b, *c = (sim.initial_state(x) for x in (x0, x0, *(x0 + d for d in nudges)))
    for s in (a, b, *c):
        _pair(sim, s, (0.6, -0.3))
    got = sim.rollout(a, u)
    want = numpy_model.rollout(sim, b, u)
    nudged = [numpy_model.rollout(sim, s, u) for s in c]

    def per_flight(x, y):
        return np.abs(x - y).reshape(6, -1).max(axis=1)

    def tol(name):
        # Relative to the flight's largest value; the loads divide a circulation difference by
        # the sub-step (down to Δt/25 in the encounter), which scales their round-off up. The
        # kernel's summation order differs from the reference's at every step, a nudge only
        # once, and the encounter amplifies either by up to ~1e8: 10× the largest nudged
        # drift or 1e-6 of the flight's scale (step by step, from the same state, the two
        # agree to 1e-13: `test_kernel_matches_numpy_reference_step_by_step`).
        rel = 3e-9 if name in ("force", "moment") else 1e-10
        scale = np.maximum(1.0, np.abs(getattr(want, name)).reshape(6, -1).max(axis=1))
        drift = np.max([per_flight(getattr(want, name), getattr(n, name)) for n in nudged], 0)
        return np.maximum(rel * scale, np.maximum(10 * drift, 1e-6 * scale))

    # Sensitive, yet far from diverged: the encounter, resolved in sub-steps, and the wake's
    # compaction after it amplify the last bits to ~1e-7 m at most.
    assert max(per_flight(want.traj, n.traj).max() for n in nudged) < 1e-6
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


def test_kernel_matches_numpy_reference_step_by_step():
    """The same flights one step at a time, the kernel started each step from the
    reference's state: through the pair's encounter (sub-steps, the wake over N_w,max) and
    the compaction after it, each step agrees to round-off, where the free-running flights
    above can only be held to the reference's own sensitivity."""
    sim = Simulator(GliderParams(), VPMParams(max_wake=20), 0.005)
    x0, u = _flight(6, 100, seed=4)
    ref = sim.initial_state(x0)
    _pair(sim, ref, (0.6, -0.3))
    most = 0
    for t in range(100):
        mine = ref.copy()
        got = sim.rollout(mine, u[:, t : t + 1])
        want = numpy_model.rollout(sim, ref, u[:, t : t + 1])
        np.testing.assert_array_equal(mine.wake_count, ref.wake_count)
        most = max(most, int(ref.wake_count.max()))
        live = np.arange(ref.vortices.shape[2])[None, :] < (4 + ref.wake_count)[:, None]
        for row in range(3):
            diff = np.where(live, mine.vortices[:, row] - ref.vortices[:, row], 0)
            np.testing.assert_allclose(diff, 0, atol=1e-12, err_msg=f"step {t}, row {row}")
        np.testing.assert_allclose(mine.glider, ref.glider, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got.force, want.force, rtol=0, atol=1e-11)
    assert most > 100 and (ref.wake_count == 20).all()  # the encounter's wake, compacted


def test_the_wake_compaction_after_an_encounter_matches_the_reference():
    """A wake over N_w,max at a step without sub-steps (as after an encounter) is merged
    back by `compact_wake`, 16 merges a step: 55 vortices to 20 in three steps, the kernel
    and the reference alike to round-off (no chaotic encounter to amplify it)."""
    big = Simulator(GliderParams(), VPMParams(max_wake=60), 0.01)
    x0 = np.tile([0.0, 0.0, 0.0, 0.0, 7.0, 0.0, 0.0], (3, 1))
    x0[:, 4] += [0.0, 0.3, -0.3]
    full = big.initial_state(x0)
    u = np.full((3, 40), -4.0)
    big.rollout(full, u)
    assert (full.wake_count > 50).all()
    sim = Simulator(GliderParams(), VPMParams(max_wake=20), 0.01)
    a = sim.initial_state(x0)
    slots = a.vortices.shape[2]
    a.vortices[:] = full.vortices[:, :, :slots]
    a.wake_count[:], a.gamma_bound[:], a.glider[:] = full.wake_count, full.gamma_bound, full.glider
    b = a.copy()
    total = a.vortices[:, 2].sum(1)
    got = sim.rollout(a, u[:, :1])
    assert (a.wake_count == full.wake_count - 16).all()  # back to its count, then 16 merges
    want = numpy_model.rollout(sim, b, u[:, :1])
    got = sim.rollout(a, u[:, 1:4])
    want = numpy_model.rollout(sim, b, u[:, 1:4])
    assert (a.wake_count == 20).all() and (b.wake_count == 20).all()
    np.testing.assert_allclose(got.traj, want.traj, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.force, want.force, rtol=0, atol=1e-12)
    live = np.arange(slots)[None, :] < (4 + a.wake_count)[:, None]
    for row in range(3):
        np.testing.assert_allclose(
            np.where(live, a.vortices[:, row] - b.vortices[:, row], 0), 0, atol=1e-12
        )
    assert np.abs(got.total_circulation).max() < 1e-12 and np.isfinite(total).all()  # Kelvin


def test_at_planner_step_kernel_differs_from_reference_only_by_roundoff_sensitivity():
    """At Δt = 0.01 s, with the paper's pair blowing on the wing, the reference perturbed by
    1e-15 m/s in ẋ₀, ż₀ or θ̇₀ drifts from itself within 30 steps; the kernel stays within
    that envelope (10× its largest). The kernel's Woodbury-corrected solve meets the
    reference's direct one. Resolved in sub-steps, the encounter amplifies 1e-15 to ~1e-7 m
    by the time the wake is compacted (step 21), and the near wake it leaves by ×10 every
    ~4 steps after (~1e-6 m at step 30, 0.1 m at 50; kernel and reference alike). One
    direction alone is a noisy envelope: in chaos the kernel's difference over ẋ₀'s alone
    ranged 0.4–10× along the flight."""
    sim = Simulator(GliderParams(), VPMParams(max_wake=30), 0.01)
    x0, u = _flight(6, 100, seed=4)
    u = u[:, :30]
    nudges = [np.zeros(7)] + [1e-15 * np.eye(7)[i] for i in (4, 5, 6)]
    states = [sim.initial_state(x0 + d) for d in nudges]
    kernel_state = sim.initial_state(x0)
    for s in (*states, kernel_state):
        _pair(sim, s, (0.6, -0.3))
    base, *nudged = (numpy_model.rollout(sim, s, u) for s in states)
    kernel = sim.rollout(kernel_state, u)
    assert np.abs(base.force).max() > 5.0  # the pair's gust: the flight alone stays under 3 N
    envelope = max(np.abs(base.traj - n.traj).max() for n in nudged)
    assert 1e-13 < envelope < 1e-4  # sensitive, yet far from diverged
    assert np.abs(kernel.traj - base.traj).max() < 10 * envelope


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
