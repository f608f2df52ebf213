"""Local tracking policy (paper §IV-B): a time-varying linear model of the 7 observable glider
states fitted from perturbed rollouts, and discrete TVLQR on it.

Structure of the linearization. The glider step (`glider.glider_step`) is
v' = v + Δt a(θ, φ, ẋ, ż, θ̇, u; wake), q' = q + Δt (v + W (v' − v)), φ' = φ + Δt u, with
q = (x, z, θ), v = (ẋ, ż, θ̇) and W = diag(½, ½, 1): x and z by the step's mean velocity,
θ by the new one. The accelerations a do not depend on x or z (translation invariance, the
wake moving along), so only their 3×5 block Â over (θ, φ, ẋ, ż, θ̇) and 3×1 block B̂ over
u are unknown; every kinematic row is known exactly. (The block matrices printed in the paper
are garbled: its A_k puts an identity on the positions.) With ∂a = Â δs + B̂ δu, s the five
states above, the discrete model is

    A_k = I + Δt E_φ + [W Δt² Â; 0; Δt Â] on the s columns,   B_k = Δt e_φ + [W Δt² B̂; 0; Δt B̂],

rows ordered (x, z, θ | φ | ẋ, ż, θ̇). `fit_least_squares` estimates Â, B̂ per step from
K rollouts (paper Eq. synthesis), `finite_difference` is the paper's baseline, and
`tvlqr` solves the backward Riccati recursion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .glider import NX, PHI, THETA, THETADOT, XDOT, ZDOT, X, Z

#: The states the accelerations depend on, s = (θ, φ, ẋ, ż, θ̇).
ACC_INPUTS = [THETA, PHI, XDOT, ZDOT, THETADOT]
POSITIONS, VELOCITIES = [X, Z, THETA], [XDOT, ZDOT, THETADOT]
#: W: each position's share of the step's new velocity (`glider.glider_step`).
NEW_VELOCITY_SHARE = [0.5, 0.5, 1.0]


@dataclass
class LinearModel:
    """x_{k+1} - x̄_{k+1} ≈ A_k (x_k - x̄_k) + B_k (u_k - ū_k), k = 0 … N-1.

    A (N, 7, 7), B (N, 7, 1); a_hat (N, 3, 5), b_hat (N, 3, 1) the fitted acceleration blocks;
    residual (N,) RMS acceleration residual of the fit [SI] (zero for finite differences).
    """

    A: np.ndarray
    B: np.ndarray
    a_hat: np.ndarray
    b_hat: np.ndarray
    residual: np.ndarray


def assemble(a_hat: np.ndarray, b_hat: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Discrete A_k, B_k from the acceleration blocks with the integrator's exact kinematics."""
    n = a_hat.shape[0]
    A = np.tile(np.eye(NX), (n, 1, 1))
    B = np.zeros((n, NX, 1))
    A[:, PHI, PHI] = 1.0
    B[:, PHI, 0] = dt
    for i_v, i_q in zip(VELOCITIES, POSITIONS, strict=True):
        A[:, i_q, i_v] += dt  # q' = q + Δt v + W Δt² a
    for row, (i_v, i_q, w) in enumerate(
        zip(VELOCITIES, POSITIONS, NEW_VELOCITY_SHARE, strict=True)
    ):
        for col, j in enumerate(ACC_INPUTS):
            A[:, i_v, j] += dt * a_hat[:, row, col]
            A[:, i_q, j] += w * dt * dt * a_hat[:, row, col]
        B[:, i_v, 0] += dt * b_hat[:, row, 0]
        B[:, i_q, 0] += w * dt * dt * b_hat[:, row, 0]
    return A, B


def accelerations(traj: np.ndarray, dt: float) -> np.ndarray:
    """a_k = (v_{k+1} - v_k)/Δt from trajectories (..., N+1, 7) → (..., N, 3)."""
    v = traj[..., VELOCITIES]
    return np.diff(v, axis=-2) / dt


def applied_rates(traj: np.ndarray, dt: float) -> np.ndarray:
    """The elevator rates the glider actually followed, Δφ/Δt (limits included), (..., N)."""
    return np.diff(traj[..., PHI], axis=-1) / dt


def fit_least_squares(
    nominal: np.ndarray, samples: np.ndarray, dt: float, ridge: float = 1e-9
) -> LinearModel:
    """Fit Â, B̂ per step (paper Eq. synthesis) from K sampled trajectories around a nominal.

    nominal (N+1, 7) states; samples (K, N+1, 7). The inputs are read back from the
    trajectories (Δφ/Δt), so elevator limits are what the glider did. Each step solves
    min ‖[δs δu 1] Θ − δa‖² over the K samples; the intercept absorbs the unobserved wake's
    mean effect and is not part of the model. `ridge` keeps rank-deficient steps finite.
    """
    a_nom, a = accelerations(nominal, dt), accelerations(samples, dt)
    u_nom, u = applied_rates(nominal, dt), applied_rates(samples, dt)
    ds = samples[:, :-1, ACC_INPUTS] - nominal[None, :-1, ACC_INPUTS]  # (K, N, 5)
    du = (u - u_nom[None])[..., None]  # (K, N, 1)
    X_ = np.concatenate([ds, du, np.ones_like(du)], -1).transpose(1, 0, 2)  # (N, K, 7)
    Y = (a - a_nom[None]).transpose(1, 0, 2)  # (N, K, 3)
    # A sample that diverged drops out of the steps where it is not finite (one NaN would
    # otherwise carry into every gain through the Riccati sweep and lose the replan).
    ok = np.isfinite(X_).all(-1) & np.isfinite(Y).all(-1)  # (N, K)
    X_ = np.where(ok[..., None], X_, 0.0)
    Y = np.where(ok[..., None], Y, 0.0)
    scale = np.maximum(np.abs(X_).max(axis=1, keepdims=True), 1e-12)  # column scaling
    Xs = X_ / scale
    gram = Xs.transpose(0, 2, 1) @ Xs + ridge * np.eye(X_.shape[2])
    theta = np.linalg.solve(gram, Xs.transpose(0, 2, 1) @ Y) / scale.transpose(0, 2, 1)
    resid = X_ @ theta - Y
    a_hat = theta[:, :5].transpose(0, 2, 1)
    b_hat = theta[:, 5:6].transpose(0, 2, 1)
    A, B = assemble(a_hat, b_hat, dt)
    rms = np.sqrt((resid**2).sum(axis=(1, 2)) / np.maximum(3 * ok.sum(axis=1), 1))
    return LinearModel(A, B, a_hat, b_hat, rms)


def finite_difference(
    step_fn, nominal: np.ndarray, u_nom: np.ndarray, dt: float, eps: np.ndarray
) -> LinearModel:
    """The paper's baseline: central differences of one model step around each nominal step.

    step_fn(k, x (M, 7), u (M,)) → next glider states (M, 7) from the nominal's full model
    state at step k (wake included). eps (6,) perturbation sizes for s = (θ, φ, ẋ, ż, θ̇) and u.
    Each pair's difference is taken against the perturbation the glider realized, as the
    least-squares fit reads its inputs back (Δφ/Δt): at an elevator stop or the rate limit
    one side does not move, and dividing by 2ε there halved B̂ (a one-sided difference is
    what remains; no authority at all gives 0).
    """
    n = len(u_nom)
    a_hat, b_hat = np.zeros((n, 3, 5)), np.zeros((n, 3, 1))
    for k in range(n):
        x = np.repeat(nominal[k][None], 12, axis=0)
        u = np.repeat(u_nom[k], 12)
        for c, j in enumerate(ACC_INPUTS):
            x[2 * c, j] += eps[c]
            x[2 * c + 1, j] -= eps[c]
        u[10] += eps[5]
        u[11] -= eps[5]
        nxt = step_fn(k, x, u)
        acc = (nxt[:, VELOCITIES] - x[:, VELOCITIES]) / dt  # (12, 3)
        d = np.column_stack([x[:, ACC_INPUTS], (nxt[:, PHI] - x[:, PHI]) / dt])  # (12, 6)
        # without a limit in the way d's pair differences are diag(2ε): central differences
        diff = np.linalg.lstsq(d[0::2] - d[1::2], acc[0::2] - acc[1::2], rcond=None)[0]
        a_hat[k] = diff[:5].T
        b_hat[k] = diff[5:].T
    A, B = assemble(a_hat, b_hat, dt)
    return LinearModel(A, B, a_hat, b_hat, np.zeros(n))


def tvlqr(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, Q_f: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Discrete TVLQR by the backward Riccati recursion from S_N = Q_f.

    H_k = (R + B_kᵀ S_{k+1} B_k)⁻¹ B_kᵀ S_{k+1} A_k,
    S_k = Q + A_kᵀ S_{k+1} (A_k - B_k H_k). Returns gains (N, nu, nx) and S (N+1, nx, nx).
    """
    n = A.shape[0]
    S = np.zeros((n + 1, *Q.shape))
    H = np.zeros((n, B.shape[2], A.shape[1]))
    S[n] = Q_f
    for k in range(n - 1, -1, -1):
        sb = S[k + 1] @ B[k]
        H[k] = np.linalg.solve(R + B[k].T @ sb, sb.T @ A[k])
        S[k] = Q + A[k].T @ S[k + 1] @ (A[k] - B[k] @ H[k])
        S[k] = 0.5 * (S[k] + S[k].T)
    return H, S
