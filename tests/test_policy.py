"""Least-squares system synthesis and TVLQR against closed forms and scipy."""

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from vpm_taichi.glider import NX, PHI, THETA, THETADOT, XDOT, ZDOT, X, Z
from vpm_taichi.policy import assemble, fit_least_squares, tvlqr

DT = 0.01


def test_riccati_converges_to_the_discrete_are():
    rng = np.random.default_rng(0)
    a = np.eye(4) + 0.05 * rng.normal(size=(4, 4))
    b = rng.normal(size=(4, 2))
    q, r = np.diag([1.0, 2.0, 0.5, 1.5]), np.diag([0.3, 0.7])
    n = 800
    H, S = tvlqr(np.repeat(a[None], n, 0), np.repeat(b[None], n, 0), q, r, np.zeros((4, 4)))
    s_inf = solve_discrete_are(a, b, q, r)
    k_inf = np.linalg.solve(r + b.T @ s_inf @ b, b.T @ s_inf @ a)
    np.testing.assert_allclose(S[0], s_inf, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(H[0], k_inf, rtol=1e-8, atol=1e-8)


def test_scalar_riccati_closed_form():
    """x' = x + u, Q = R = 1: S = (1 + √5)/2, the golden ratio."""
    H, S = tvlqr(np.ones((200, 1, 1)), np.ones((200, 1, 1)), np.eye(1), np.eye(1), np.eye(1))
    assert S[0, 0, 0] == pytest.approx((1 + 5**0.5) / 2, rel=1e-12)


def _true_blocks(n):
    t = np.linspace(0, 1, n)[:, None, None]
    a_hat = np.array(
        [[-2.0, 0.5, -0.3, 0.1, 0.2], [8.0, -1.0, 0.2, -0.6, 0.0], [-30.0, -40.0, 0.5, 0.3, -4.0]]
    )[None] * (1 + 0.3 * t)
    b_hat = np.array([[0.1], [-0.4], [-2.5]])[None] * (1 - 0.2 * t)
    return a_hat, b_hat


def _sampled_system(n=40, k=400, noise=1e-3, seed=1):
    """K trajectories about an affine nominal whose deviations obey the known linear model
    exactly, plus acceleration noise: (nominal, samples, the inputs' perturbations δu)."""
    rng = np.random.default_rng(seed)
    a_hat, b_hat = _true_blocks(n)
    A, B = assemble(a_hat, b_hat, DT)
    nominal = np.zeros((n + 1, NX))
    nominal[0] = [0, 0, 0.2, -0.1, 6.5, -0.5, 0.3]
    u_nom = np.sin(np.arange(n) * 0.3)
    for i in range(n):
        nominal[i + 1] = nominal[i] + 0.01 * np.arange(NX)
        nominal[i + 1, PHI] = nominal[i, PHI] + DT * u_nom[i]
    x = np.repeat(nominal[None], k, 0).copy()
    x[:, 0] += rng.normal(0, 0.05, (k, NX))
    du = rng.normal(0, 2.0, (k, n))
    for i in range(n):
        dx = x[:, i] - nominal[i]
        dx_next = dx @ A[i].T + du[:, i : i + 1] @ B[i].T
        dx_next[:, [XDOT, ZDOT, THETADOT]] += DT * rng.normal(0, noise, (k, 3))  # acc. noise
        x[:, i + 1] = nominal[i + 1] + dx_next
    return nominal, x, du


def test_a_diverged_sample_drops_out_of_the_fit_where_it_is_not_finite():
    """One perturbed rollout that diverges (NaN from step 12) must not take the whole fit,
    and the replan with it: from there the fit is the one without that sample."""
    nominal, x, _ = _sampled_system()
    bad = x.copy()
    bad[7, 13:] = np.nan
    with_nan = fit_least_squares(nominal, bad, DT)
    without = fit_least_squares(nominal, np.delete(x, 7, axis=0), DT)
    assert np.isfinite(with_nan.A).all() and np.isfinite(with_nan.residual).all()
    np.testing.assert_allclose(with_nan.A[12:], without.A[12:], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(with_nan.residual[12:], without.residual[12:], rtol=1e-9)
    assert not np.allclose(with_nan.A[:12], without.A[:12], rtol=1e-12, atol=0)  # used there


def test_least_squares_recovers_a_known_linear_system_and_keeps_its_zeros():
    n, k, noise = 40, 400, 1e-3
    a_hat, b_hat = _true_blocks(n)
    nominal, x, du = _sampled_system(n, k, noise)
    model = fit_least_squares(nominal, x, DT)
    # OLS standard errors σ √diag((XᵀX)⁻¹) of each step's regression [δs δu 1]:
    # every fitted coefficient lies within 5 of them of the truth.
    ds = x[:, :-1, [THETA, PHI, XDOT, ZDOT, THETADOT]] - nominal[None, :-1, [2, 3, 4, 5, 6]]
    reg = np.concatenate([ds, du[..., None], np.ones((k, n, 1))], -1).transpose(1, 0, 2)
    se = noise * np.sqrt(np.diagonal(np.linalg.inv(reg.transpose(0, 2, 1) @ reg), 0, 1, 2))
    assert np.all(np.abs(model.a_hat - a_hat) < 5 * se[:, None, :5])
    assert np.all(np.abs(model.b_hat - b_hat)[..., 0] < 5 * se[:, None, 5])
    assert np.abs(model.a_hat - a_hat).max() > 0  # noise really was there
    assert model.residual.max() == pytest.approx(noise, rel=0.2)
    # Imposed structure: x and z never feed back, φ' = φ + Δt u exactly, kinematic rows exact.
    for M in (model.A,):
        assert np.all(M[:, :, [X, Z]] == np.eye(NX)[None][:, :, [X, Z]])
        np.testing.assert_array_equal(M[:, PHI], np.eye(NX)[PHI][None].repeat(n, 0))
    assert np.all(model.B[:, PHI, 0] == DT)
    np.testing.assert_allclose(model.A[:, X, XDOT], DT + 0.5 * DT**2 * model.a_hat[:, 0, 2])
    np.testing.assert_allclose(model.A[:, THETA, PHI], DT**2 * model.a_hat[:, 2, 1])
    np.testing.assert_allclose(model.A[:, THETA, Z], 0.0, atol=0)


def _elevator_only_step(k, x, u):
    """The glider step with no wing loads (elevator and gravity only), as a `step_fn`."""
    from vpm_taichi.glider import GliderParams
    from vpm_taichi.numpy_model import glider_step

    return glider_step(x, u, np.zeros((len(x), 2)), np.zeros(len(x)), GliderParams(), DT)


def test_finite_differences_at_an_elevator_stop_are_one_sided():
    """The paper's FD baseline at the lower stop: −ε of elevator rate cannot move φ, so the
    pair's difference spans ε, not 2ε (dividing by 2ε halved B̂); away from the stop it is
    the plain central difference."""
    from vpm_taichi.glider import GliderParams
    from vpm_taichi.policy import finite_difference

    gp = GliderParams()
    step = _elevator_only_step

    def acc(x, u):
        return (
            step(0, x[None], np.array([u]))[0, [XDOT, ZDOT, THETADOT]] - x[[XDOT, ZDOT, THETADOT]]
        ) / DT

    eps = np.array([1e-3, 1e-3, 1e-2, 1e-2, 1e-2, 1.0])
    for phi, one_sided in ((gp.elevator_min, True), (-0.3, False)):
        x0 = np.array([0.0, 0.0, 0.2, phi, 7.0, -0.5, 0.3])
        nominal = np.stack([x0, step(0, x0[None], np.zeros(1))[0]])
        b = finite_difference(step, nominal, np.zeros(1), DT, eps).b_hat[0, :, 0]
        up, down = acc(x0, eps[5]), acc(x0, -eps[5])
        want = (up - acc(x0, 0.0)) / eps[5] if one_sided else (up - down) / (2 * eps[5])
        np.testing.assert_allclose(b, want, rtol=1e-9, atol=1e-12)
        assert np.abs(b).max() > 1e-3


def test_the_linear_model_is_the_glider_steps_own_jacobian():
    """A_k, B_k assembled from the acceleration blocks are the Jacobian of the glider step
    itself (elevator and gravity only, away from the stops): the position rows follow the
    step's kinematics (x, z by the mean velocity, θ by the new one), not a guess at them."""
    from vpm_taichi.policy import finite_difference

    step = _elevator_only_step

    x0 = np.array([0.0, 0.0, 0.2, -0.3, 7.0, -0.5, 0.3])
    nominal = np.stack([x0, step(0, x0[None], np.zeros(1))[0]])
    eps = np.array([1e-5, 1e-5, 1e-4, 1e-4, 1e-4, 1e-3])
    model = finite_difference(step, nominal, np.zeros(1), DT, eps)
    h = 1e-6
    jac = np.empty((NX, NX + 1))
    for j in range(NX + 1):
        d = np.zeros(NX + 1)
        d[j] = h
        up = step(0, (x0 + d[:NX])[None], np.array([d[NX]]))[0]
        down = step(0, (x0 - d[:NX])[None], np.array([-d[NX]]))[0]
        jac[:, j] = (up - down) / (2 * h)
    assert np.abs(jac[[X, Z, THETA]][:, [THETA, PHI]]).max() > 1e-4  # the rows carry loads
    np.testing.assert_allclose(model.A[0], jac[:, :NX], atol=1e-8)
    np.testing.assert_allclose(model.B[0, :, 0], jac[:, NX], atol=1e-8)
