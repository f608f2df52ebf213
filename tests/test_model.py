"""The vortex particle model against classical aerodynamics and its own invariants (f64, CPU)."""

import math

import numpy as np
import pytest

from vpm_taichi.glider import GliderParams
from vpm_taichi.model import (
    ATTACHED,
    SEPARATED,
    PlateLayout,
    Ring,
    VPMParams,
    influence_matrix,
    inverse_influence,
    kelvin_ring_circulation,
    pair_strength_from_speed,
)
from vpm_taichi.rollout import Simulator
from vpm_taichi.validation import impulsive_run

GLIDER = GliderParams()
C = GLIDER.chord
U = 7.0
#: Wagner's function φ(s), s = 2Ut/c (exact values, Jones 1940 / Bisplinghoff table).
WAGNER = {2: 0.6693, 4: 0.7580, 6: 0.8126, 10: 0.8750, 20: 0.9366, 50: 0.9768}
WAGNER_TOL = {2: 0.08, 4: 0.04, 6: 0.04, 10: 0.02, 20: 0.02, 50: 0.02}


def _make(dt: float = 0.01, **overrides) -> Simulator:
    vpm = {"decay_rate": 0.0} | overrides
    return Simulator(GLIDER, VPMParams(**vpm), dt)


def _impulsive(alpha_deg, n_b, frac, cfl, s_end=50.0, alpha_crit_deg=60.0):
    """(s, C_N, result, sim) of an impulsive start; offset = core = frac·c."""
    return impulsive_run(GLIDER, alpha_deg, n_b, frac, cfl, s_end, alpha_crit_deg)


def _wagner_errors(s, cn, alpha):
    steady = 2 * math.pi * math.sin(alpha) * math.cos(alpha)
    return {sv: cn[np.argmin(abs(s - sv))] / steady / ph - 1 for sv, ph in WAGNER.items()}


def test_influence_matrix_is_no_through_flow_and_kelvin():
    layout = PlateLayout.build(VPMParams(), C)
    inv = inverse_influence(layout)
    for mode, shed in ((ATTACHED, False), (SEPARATED, True)):
        k = influence_matrix(layout, shed)
        m = k.shape[0]
        assert m == len(layout.bound) + (2 if shed else 1)
        assert np.all(k[-1] == 1.0)  # Kelvin row
        # The LE-most bound vortex (CCW, l_b/2 aft of the LE point, i.e. at -x for θ = 0)
        # induces +1/(2π · l_b/2) along n there.
        if shed:
            assert k[0, 0] == pytest.approx(1 / (math.pi * layout.panel_length))
        rhs = np.random.default_rng(0).normal(size=len(layout.bound) + 2)
        gam = inv[mode] @ rhs
        rows = rhs if shed else rhs[1:]
        unknowns = gam if shed else np.delete(gam, len(layout.bound))
        np.testing.assert_allclose(k @ unknowns, rows, atol=1e-9)
        if not shed:
            assert gam[len(layout.bound)] == 0.0  # no LEV when attached


def test_impulsive_start_follows_wagner():
    alpha = math.radians(5.0)
    s, cn, res, sim = _impulsive(5.0, 20, 0.02, 0.05)
    assert res.shed.sum() == 0  # below α_crit: no LEV
    for sv, err in _wagner_errors(s, cn, alpha).items():
        assert abs(err) < WAGNER_TOL[sv], f"s={sv}: C_N/C_N,steady off Wagner by {err:+.3f}"
    gamma_steady = math.pi * U * C * math.sin(alpha)
    assert res.bound_circulation[0, -1] == pytest.approx(gamma_steady, rel=0.04)
    # Centre of pressure behind the LE, from the moment about the reference point.
    n = np.array([-math.sin(alpha), math.cos(alpha)])
    x_cp = sim.layout.reference - res.moment[0, -1] / (res.force[0, -1] @ n)
    assert 0.24 * C < x_cp < 0.28 * C


def test_wagner_error_shrinks_when_discretization_is_refined_together():
    """Doubling N_b while halving U·Δt/c, shed offset and core (DESIGN.md: refine together)."""
    alpha = math.radians(5.0)
    coarse = _wagner_errors(*_impulsive(5.0, 20, 0.02, 0.05, s_end=20)[:2], alpha)
    fine = _wagner_errors(*_impulsive(5.0, 40, 0.01, 0.025, s_end=20)[:2], alpha)
    for sv in (2, 4, 6, 10, 20):
        assert abs(fine[sv]) < abs(coarse[sv]), (sv, coarse[sv], fine[sv])


@pytest.mark.parametrize("alpha_deg", [5.0, 20.0])
def test_bernoulli_force_agrees_with_impulse_method(alpha_deg):
    """Independent load path: F = -ρ s d/dt Σ Γ_k (z_k, -x_k) over all vortices."""
    s, cn, res, sim = _impulsive(alpha_deg, 20, 0.02, 0.05, s_end=30, alpha_crit_deg=15.0)
    a = math.radians(alpha_deg)
    n = np.array([-math.sin(a), math.cos(a)])
    f_imp = -GLIDER.air_density * GLIDER.span * np.diff(res.impulse[0], axis=0) / sim.dt
    q = 0.5 * GLIDER.air_density * U**2 * C * GLIDER.span
    cn_imp = np.concatenate([[np.nan], f_imp @ n / q])
    late = s > 4
    if alpha_deg < 15:
        assert res.shed.sum() == 0
        assert cn[late].mean() == pytest.approx(cn_imp[late].mean(), rel=0.01)
    else:
        # Shed every step once the circulation has built the LE suction past its critical value.
        assert res.shed[0, s > 4].all()
        # DESIGN.md: the shed-flux LEV term agrees with the impulse method to ~0.07.
        assert cn[late].mean() == pytest.approx(cn_imp[late].mean(), abs=0.12)
        assert cn[late].mean() > 0.8


def _far_pair_sim(core_radius_chords: float = 0.02) -> Simulator:
    return _make(0.002, core_radius_chords=core_radius_chords, max_wake=600)


def _pair_speed(sim: Simulator, gamma=None, speed=None, d=0.28, steps=200):
    """Velocity of a pair 100 m from a stationary plate, from its midpoint's displacement."""
    state = sim.initial_state(np.zeros(7))
    if speed is not None:
        gamma = sim.inject(state, Ring((100.0, 0.0), math.pi / 2, d, speed))
    else:
        state.inject_pair((100.0, 0.0), math.pi / 2, d, gamma, sim.layout.core_radius)

    def midpoint():
        return np.array([state.disturbance_x[0, :2].mean(), state.disturbance_z[0, :2].mean()])

    mid0 = midpoint()
    sim.rollout(state, kinematics=np.zeros((steps, 7)))
    assert state.disturbance_active[0, 0] == 1
    disp = midpoint() - mid0
    return disp / (steps * sim.dt), gamma


def test_free_pair_self_propels_at_point_vortex_speed():
    d, gamma = 0.28, 2.0
    sim = _far_pair_sim()
    vel, _ = _pair_speed(sim, gamma=gamma, d=d)
    expected = gamma / (2 * math.pi * d)
    assert vel[1] == pytest.approx(expected, rel=0.01)  # travels along +z as injected
    assert abs(vel[0]) < 0.01 * expected


def test_pair_strength_inverts_regularized_kernel():
    """With r_c = d/2 the regularized pair is 3% slower than point vortices: Γ accounts for it."""
    d = 0.28
    sim = _far_pair_sim(core_radius_chords=0.5 * d / C)
    vel, gamma = _pair_speed(sim, speed=7.5, d=d)
    assert vel[1] == pytest.approx(7.5, rel=0.005)
    assert gamma / (2 * math.pi * d) == pytest.approx(7.5 * math.sqrt(1 + 1 / 16), rel=1e-9)
    assert pair_strength_from_speed(7.5, d, 0.0) == pytest.approx(2 * math.pi * d * 7.5)


def _perch_inputs(batch: int, steps: int, seed: int = 0):
    """Pull-up elevator commands that drive the wing past α_crit, varied per instance."""
    rng = np.random.default_rng(seed)
    u = np.full((batch, steps), -3.0) + rng.normal(0.0, 2.0, (batch, steps))
    u[:, steps // 3 :] = rng.normal(0.0, 2.0, (batch, steps - steps // 3))
    x0 = np.tile([0.0, 0.0, 0.0, 0.0, 7.0, 0.0, 0.0], (batch, 1))
    x0[:, 4] += rng.uniform(-1.0, 1.0, batch)
    x0[:, 2] += rng.uniform(-0.05, 0.05, batch)
    return x0, u


def test_kelvin_holds_every_step_with_decay_merging_and_disturbance():
    sim = Simulator(GLIDER, VPMParams(decay_rate=0.5, max_wake=20), 0.01)
    x0, u = _perch_inputs(4, 100)
    state = sim.initial_state(x0)
    state.inject_pair((2.0, -0.6), math.pi / 2, 0.28, 3.0, 0.03)
    res = sim.rollout(state, u)
    assert res.shed.any() and not res.shed.all()  # both shedding modes were exercised
    assert state.wake_count.max() == 20  # merging was active
    assert np.abs(res.total_circulation).max() < 1e-9
    assert np.abs(res.bound_circulation).max() > 1e-2  # not trivially zero
    np.testing.assert_allclose(state.total_circulation(), 0.0, atol=1e-9)


def test_instance_of_a_batch_equals_a_single_run():
    sim = Simulator(GLIDER, VPMParams(max_wake=30), 0.01)
    x0, u = _perch_inputs(64, 60, seed=1)
    batch = sim.rollout(sim.initial_state(x0), u)
    assert np.ptp(batch.traj[:, -1, 0]) > 0.1  # the inputs really differ
    for b in (0, 17, 63):
        single = sim.rollout(sim.initial_state(x0[b]), u[b])
        for name in ("traj", "force", "moment", "bound_circulation", "impulse"):
            np.testing.assert_allclose(
                getattr(batch, name)[b], getattr(single, name)[0], rtol=0, atol=1e-12
            )


def _sparse_wake_state(sim: Simulator, n: int, rng):
    """A state with n far-apart weak wake particles (they barely move) and one pair."""
    state = sim.initial_state(np.zeros(7))
    state.wake_x[0, :n] = rng.uniform(-1.0, 1.0, n) * 50.0 + 200.0
    state.wake_z[0, :n] = rng.uniform(-1.0, 1.0, n) * 50.0
    state.wake_gamma[0, :n] = rng.uniform(-1e-3, 1e-3, n)
    state.wake_gamma[0, :n] -= state.wake_gamma[0, :n].mean()  # Kelvin: no bound Γ yet
    state.wake_count[0] = n
    state.inject_pair((-100.0, 0.0), math.pi / 2, 0.28, 2.0, 0.03)
    return state


@pytest.mark.parametrize("rule", ["weighted", "mean"])
def test_merging_combines_the_two_oldest_and_caps_the_count(rule):
    n_max = 12
    sim = _make(0.01, max_wake=n_max, merge_rule=rule)
    rng = np.random.default_rng(3)
    state = _sparse_wake_state(sim, n_max, rng)
    before_pos = np.stack([state.wake_x[0, :n_max], state.wake_z[0, :n_max]], -1)
    before_gam = state.wake_gamma[0, :n_max].copy()
    dist_gam = state.disturbance_gamma.copy()
    # One step sheds one TEV → one merge. The plate moves along its chord (α = 0): at rest the
    # LE suction criterion has no airspeed to scale with.
    still = np.zeros((1, 7))
    still[0, 4] = 1.0
    sim.rollout(state, kinematics=still)
    assert state.wake_count[0] == n_max
    g0, g1 = before_gam[:2]
    assert state.wake_gamma[0, 0] == pytest.approx(g0 + g1, abs=1e-15)
    w = np.array([abs(g0), abs(g1)]) if rule == "weighted" else np.ones(2)
    expected = (w[0] * before_pos[0] + w[1] * before_pos[1]) / w.sum()
    np.testing.assert_allclose([state.wake_x[0, 0], state.wake_z[0, 0]], expected, atol=1e-6)
    # The rest moved down one slot, oldest first; the new TEV is last.
    np.testing.assert_allclose(state.wake_gamma[0, 1 : n_max - 1], before_gam[2:], atol=1e-15)
    # Circulation is conserved and the disturbance is untouched by merging.
    np.testing.assert_allclose(state.total_circulation(), 0.0, atol=1e-12)
    np.testing.assert_array_equal(state.disturbance_gamma, dist_gam)
    assert state.disturbance_active[0, 0] == 1


def test_disturbance_is_never_merged_over_a_long_flight():
    sim = Simulator(GLIDER, VPMParams(max_wake=8), 0.01)
    x0, u = _perch_inputs(1, 80)
    state = sim.initial_state(x0)
    state.inject_pair((30.0, 0.0), math.pi / 2, 0.28, 2.0, 0.03)
    res = sim.rollout(state, u, record_wake=True)
    assert res.wake.count.max() == 8
    assert state.disturbance_active[0, 0] == 1
    assert state.disturbance_gamma[0, 0] == 2.0 and state.disturbance_gamma[0, 1] == -2.0


@pytest.mark.parametrize("center_x, removed", [(-0.0375, True), (1.0, False)])
def test_disturbance_pair_vanishes_when_it_crosses_the_chord(center_x, removed):
    """The paper's rule (cut: instant). A ring rising under a stationary plate (chord from
    x = 0.0375 to -0.1125 m) dies on crossing the chord line offset 2% of c below it; one
    passing beside the wing lives."""
    sim = _make(0.005, max_wake=200)
    state = sim.initial_state(np.zeros(7))
    # A real ring's imposed translation carries it into the wing; the paper's self-propelled
    # pair is turned aside by the plate's regularized field and never crosses it.
    sim.inject(
        state, Ring((center_x, -0.5), math.pi / 2, 0.28, 7.5, 0.021, "kelvin_ring", "instant")
    )
    res = sim.rollout(state, kinematics=np.zeros((30, 7)), record_wake=True)
    alive = res.wake.disturbance_active[0, :, 0]
    z_mid = res.wake.z[0, :, :2].mean(axis=1)
    if removed:
        k = int(np.argmin(alive))
        assert alive[k] == 0 and alive[:k].all() and not alive[k:].any()
        # It died at the step its centre crossed z = -0.02c (it moves ~3.75 cm per step).
        assert z_mid[k - 1] < -0.02 * C < z_mid[k - 1] + 7.5 * 1.1 * sim.dt
    else:
        assert alive.all() and z_mid[-1] > 0.1
    assert np.abs(res.total_circulation).max() < 1e-9


def test_flat_plate_wing_is_the_quasi_static_formula():
    sim = _make(0.01, wing_model="flat_plate")
    xg = np.array([0.0, 0.0, 0.3, 0.0, 6.0, -1.0, 0.0])
    res = sim.rollout(sim.initial_state(xg), np.zeros(1))
    alpha = 0.3 - math.atan2(-1.0, 6.0)
    expected = GLIDER.air_density * GLIDER.wing_area * math.sin(alpha) * 37.0
    np.testing.assert_allclose(
        res.force[0, 0], expected * np.array([-math.sin(0.3), math.cos(0.3)]), rtol=1e-12
    )
    assert res.alpha[0, 0] == pytest.approx(alpha)
    assert res.moment[0, 0] == 0.0 and res.shed[0, 0] == 0


def test_cut_pair_fades_out_over_its_travel_time():
    """cut: fade (default). Once the wing cuts it (aged from when its midpoint crossed the
    chord line within the step), the pair's Γ falls linearly to zero over d/U, whatever the
    step, with Kelvin exact throughout."""
    dt, d, u = 0.005, 0.28, 7.5
    sim = _make(dt, max_wake=200)
    state = sim.initial_state(np.zeros(7))
    gamma = sim.inject(state, Ring((-0.0375, -0.5), math.pi / 2, d, u, 0.021, "kelvin_ring"))
    res = sim.rollout(state, kinematics=np.zeros((40, 7)), record_wake=True)
    g = res.wake.gamma[0, :, 0]
    fading = np.where((g < gamma - 1e-12) & (g > 0))[0]
    assert len(fading) >= 5 and 5 < fading[0] < 30
    # Linear at Γ/(d/U) per second, from Γ to 0 within d/U (+ one step for the cut's offset).
    np.testing.assert_allclose(np.diff(g[fading]), -gamma * dt / (d / u), rtol=1e-9)
    assert len(fading) <= int(np.ceil(d / u / dt)) and g[fading[-1] + 1] == 0
    np.testing.assert_allclose(res.wake.gamma[0, :, 1], -g, atol=1e-12)
    assert not res.wake.disturbance_active[0, -1, 0]
    assert np.abs(res.total_circulation).max() < 1e-9


def test_kelvin_ring_pair_travels_at_the_measured_speed():
    """A real ring (R = 0.14 m, a = 0.15 R, 7.5 m/s) has Γ ≈ 3.5 m²/s, about a quarter of the
    paper's planarized pair; in the plane its translation is imposed, whatever the flow."""
    d, a = 0.28, 0.021
    gamma = kelvin_ring_circulation(7.5, d / 2, a)
    assert 3.2 < gamma < 3.8
    assert gamma < 0.3 * pair_strength_from_speed(7.5, d, 0.03)
    sim = _far_pair_sim()
    state = sim.initial_state(np.zeros(7))
    sim.inject(state, Ring((100.0, 0.0), math.pi / 2, d, 7.5, a, "kelvin_ring"))
    z0 = state.disturbance_z[0, :2].mean()
    sim.rollout(state, kinematics=np.zeros((200, 7)))
    assert (state.disturbance_z[0, :2].mean() - z0) / (200 * sim.dt) == pytest.approx(7.5, rel=1e-9)


@pytest.mark.parametrize("rule, band", [("convective", (-0.03, 0.03)), ("fixed", (-0.40, -0.25))])
def test_wagner_at_the_planners_step(rule, band):
    """At U·Δt/c = 0.47 (7 m/s, 10 ms, c = 0.15 m) the convective shed position keeps the
    Wagner lift within a few % at s = 2–4; the paper's fixed 0.02c offset loses a third."""
    from vpm_taichi import theory

    s, cn, _, _ = impulsive_run(GLIDER, 5.0, 20, 0.02, 0.47, s_end=4.5, shed_offset=rule)
    a = math.radians(5.0)
    ratio = cn / (2 * math.pi * math.sin(a) * math.cos(a))
    sel = (s >= 2) & (s <= 4)
    err = np.array([ratio[i] / theory.wagner(s[i]) - 1 for i in np.where(sel)[0]])
    assert band[0] < err.min() and err.max() < band[1], err


@pytest.mark.parametrize("alpha_deg, sheds", [(13.0, "never"), (17.0, "late"), (25.0, "at once")])
def test_lev_sheds_once_the_le_suction_passes_that_of_the_steady_plate_at_alpha_crit(
    alpha_deg, sheds
):
    """Suction criterion, α_crit = 15°: the circulation builds up as Wagner's φ(s), so a plate
    started at 17° reaches the critical LE suction only after s ≈ 10; at 25° at once."""
    s, _, res, _ = _impulsive(alpha_deg, 20, 0.02, 0.05, s_end=30, alpha_crit_deg=15.0)
    shed = res.shed[0] != 0
    if sheds == "never":
        assert not shed.any()
    else:
        first = s[np.argmax(shed)]
        assert (first > 5) if sheds == "late" else (first < 2)
        assert shed[s > first + 2].mean() > 0.9


@pytest.mark.parametrize("model, core", [("paper_pair", 0.03), ("kelvin_ring", 0.021)])
def test_ring_impulse_on_a_prescribed_plate_converges_in_dt(model, core):
    """A ring meeting a prescribed plate near mid-chord, z impulse as the mean over 9 aims
    within ±2 cm (a single encounter is ill-conditioned). At 10 and 5 ms it is within 20% of
    2.5 ms (measured at 10 / 5 / 2.5 ms: pair 1.44 / 1.46 / 1.45 N s, Kelvin ring 0.45 /
    0.44 / 0.44).
    Before the encounter was converged (the window from mid-chord, 0.15 c a sub-step, none
    after the cut, merging into the oldest at N_w,max) the pair gave 1.04 / 1.17 / 1.45 and
    the Kelvin ring 0.16 / 0.22 / 0.26, growing as Δt shrank. Taken whole, the 10 ms step
    gets the pair's impulse with the wrong sign (the model-step issue's −0.21 N s)."""
    from dataclasses import replace

    from vpm_taichi.validation import RING_AIMS, ring_impulse

    vpm = VPMParams()
    ring = Ring((2.646, -2.5), math.pi / 2, 0.28, 7.5, core, model=model)

    def mean_impulse(dt, vpm):
        return ring_impulse(dt, ring, GLIDER, vpm, RING_AIMS)[:, 1].mean()

    ref = mean_impulse(0.0025, vpm)
    assert ref > 0.3  # a real upward kick
    for dt in (0.01, 0.005):
        assert abs(mean_impulse(dt, vpm) - ref) < 0.2 * ref
    if model == "paper_pair":
        whole = mean_impulse(0.01, replace(vpm, encounter_step_chords=100.0))
        assert whole < 0.5 * ref


def test_the_wake_after_an_encounter_is_merged_back_without_a_lift_dip():
    """The Kelvin ring passing a prescribed plate (7 m/s, 10°) at Δt = 10 ms: the sub-steps
    fill the wake to ~300 vortices, merged back to N_w,max = 60 after it. Against the same
    rollout with a wake never merged (N_w,max 3000), the lift stays within 3% every step and
    its impulse within 0.02 N s. Folding the excess into the oldest vortex at once (the rule
    before `compact_wake`) lost 19% of the lift for a step and 0.062 N s."""
    from dataclasses import replace

    from vpm_taichi.scenarios import impulsive_start
    from vpm_taichi.validation import CONVERGENCE_RING

    dt, speed, k0 = 0.01, 7.0, 5
    t_hit = 0.05 + 2.5 / CONVERGENCE_RING.speed
    ring = replace(CONVERGENCE_RING, core_radius=0.021, model="kelvin_ring")
    ring = ring.at((speed * t_hit - 0.25 * GLIDER.chord, -2.5))
    kin = impulsive_start(speed, math.radians(10.0), 100, dt)
    lift, count = {}, {}
    for wake in (60, 3000):
        sim = Simulator(GLIDER, VPMParams(max_wake=wake), dt)
        state = sim.initial_state(kin[:1])
        first = sim.rollout(state, kinematics=kin[:k0], record_wake=True)
        sim.inject(state, ring)
        rest = sim.rollout(state, kinematics=kin[k0:], record_wake=True)
        lift[wake] = np.concatenate([first.force[0, :, 1], rest.force[0, :, 1]])
        count[wake] = np.concatenate([first.wake.count[0], rest.wake.count[0]])
    assert count[60].max() > 250 and count[60][-1] == 60  # filled, then merged back
    assert (np.abs(lift[60] - lift[3000]) < 0.03 * np.abs(lift[3000])).all()
    assert abs((lift[60] - lift[3000]).sum() * dt) < 0.02


def test_the_open_loop_perch_converges_in_dt_through_the_pull_up():
    """`perch.yaml`'s open-loop flight at t = 0.5 s (the end of the pull-up, α ≈ 25°, before
    the tumble): at 10 ms within the model-step issue's 5 cm and 0.1 rad of 0.625 ms
    (measured: 1.7 cm, 0.004 rad; 3.3 cm with symplectic Euler in x and z; 0.3125 ms is
    0.1 cm from 0.625 there). With the paper's fixed shed offset the 10 ms flight is far off
    (measured: 13.2 cm, 0.16 rad), while at 0.625 ms it is 0.4 cm from the default's: both
    rules share the limit."""

    from vpm_taichi.glider import THETA
    from vpm_taichi.missions import load_mission
    from vpm_taichi.validation import open_loop_states

    m = load_mission("perch.yaml")
    fine = open_loop_states(0.000625, (0.5,), m)[0, 0]
    coarse = open_loop_states(0.01, (0.5,), m)[0, 0]
    assert np.hypot(*(coarse[:2] - fine[:2])) < 0.05
    assert abs(coarse[THETA] - fine[THETA]) < 0.1
    fixed = m.model_copy(update={"model": m.model.model_copy(update={"shed_offset": "fixed"})})
    paper = open_loop_states(0.01, (0.5,), fixed)[0, 0]
    assert np.hypot(*(paper[:2] - fine[:2])) > 0.1
