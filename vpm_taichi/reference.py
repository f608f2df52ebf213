"""The readable reference of the model: one glider + VPM step in plain vectorized NumPy.

Same state (`BatchState`), same step order and same physics as the Taichi kernel in
`rollout_kernels.py`, written for reading rather than speed: every instance and every vortex
at once through broadcasting. The tests cross-check the kernel against it in float64, and
`vpm bench` times it as the baseline the kernel's speed-up is measured against.
"""

from __future__ import annotations

import numpy as np

from .glider import NX, PHI, THETA, THETADOT, XDOT, ZDOT, GliderParams, X, Z
from .model import SEPARATED, inverse_influence
from .rollout import BatchState, RolloutResult, Simulator

INV_2PI = 1.0 / (2.0 * np.pi)


def rot90(v: np.ndarray) -> np.ndarray:
    """ẑ × v for (..., 2) vectors."""
    return np.stack([-v[..., 1], v[..., 0]], -1)


def cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def free_velocity(points: np.ndarray, vort: np.ndarray) -> np.ndarray:
    """Velocity (B, N, 2) at points (B, N, 2) of all free vortices vort (B, 4, P) (rows x, z,
    Γ, r_c⁴), regularized."""
    d = points[:, :, None, :] - np.moveaxis(vort[:, :2], 1, 2)[:, None, :, :]
    r2 = (d * d).sum(-1)
    f = vort[:, None, 2, :] / np.sqrt(vort[:, None, 3, :] + r2 * r2)
    return (f[..., None] * rot90(d)).sum(2) * INV_2PI


def bound_velocity(points: np.ndarray, bound: np.ndarray, gamma: np.ndarray, floor2: float):
    """Velocity (B, N, 2) at points of the bound vortices at bound (B, N_b, 2), singular kernel."""
    d = points[:, :, None, :] - bound[:, None, :, :]
    f = gamma[:, None, :] / np.maximum((d * d).sum(-1), floor2)
    return (f[..., None] * rot90(d)).sum(2) * INV_2PI


def on_plate(r_le: np.ndarray, e_t: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points (B, N, 2) at distances s (N,) from the leading edge along e_t."""
    return r_le[:, None, :] + s[None, :, None] * e_t[:, None, :]


def plate_velocity(r, r_ref, v_ref, omega) -> np.ndarray:
    """Rigid plate velocity v_ref + ω ẑ×(r − r_ref) at points r (B, N, 2)."""
    return v_ref[:, None, :] + omega[:, None, None] * rot90(r - r_ref[:, None, :])


def flat_plate_force(angle: np.ndarray, vel: np.ndarray, area: float, rho: float) -> np.ndarray:
    alpha = angle - np.arctan2(vel[:, 1], vel[:, 0])
    normal = np.stack([-np.sin(angle), np.cos(angle)], -1)
    return (rho * area * np.sin(alpha) * (vel * vel).sum(-1))[:, None] * normal


def elevator_force(xg: np.ndarray, phidot: np.ndarray, gp: GliderParams):
    """Flat-plate elevator force F_e (B, 2) and the arm CG → elevator (B, 2) (paper §III-B)."""
    th, te = xg[:, THETA], xg[:, THETA] + xg[:, PHI]
    w, we = xg[:, THETADOT], xg[:, THETADOT] + phidot
    lt, le = gp.tail_arm, gp.elevator_arm
    arm_e = np.stack([-lt * np.cos(th) - le * np.cos(te), -lt * np.sin(th) - le * np.sin(te)], -1)
    ve = np.stack(
        [
            xg[:, XDOT] + lt * w * np.sin(th) + le * we * np.sin(te),
            xg[:, ZDOT] - lt * w * np.cos(th) - le * we * np.cos(te),
        ],
        -1,
    )
    return flat_plate_force(te, ve, gp.elevator_area, gp.air_density), arm_e


def glider_step(xg, u, wing_force, wing_moment, gp: GliderParams, dt: float) -> np.ndarray:
    """Symplectic-Euler glider step (paper §III-B), as `glider.glider_step`, for (B, 7) states."""
    rate = np.clip(u, -gp.elevator_rate_max, gp.elevator_rate_max)
    phi_next = np.clip(xg[:, PHI] + rate * dt, gp.elevator_min, gp.elevator_max)
    phidot = (phi_next - xg[:, PHI]) / dt
    fe, arm_e = elevator_force(xg, phidot, gp)
    th = xg[:, THETA]
    arm_w = -gp.wing_arm * np.stack([np.cos(th), np.sin(th)], -1)
    acc = (wing_force + fe) / gp.mass - np.array([0.0, gp.gravity])
    thetaddot = (cross2(arm_w, wing_force) + cross2(arm_e, fe) + wing_moment) / gp.inertia
    out = xg.copy()
    out[:, XDOT] += acc[:, 0] * dt
    out[:, ZDOT] += acc[:, 1] * dt
    out[:, THETADOT] += thetaddot * dt
    out[:, X] += out[:, XDOT] * dt
    out[:, Z] += out[:, ZDOT] * dt
    out[:, THETA] += out[:, THETADOT] * dt
    out[:, PHI] = phi_next
    return out


def segments_cross(p1, p2, q1, q2) -> np.ndarray:
    d1, d2 = cross2(q2 - q1, p1 - q1), cross2(q2 - q1, p2 - q1)
    d3, d4 = cross2(p2 - p1, q1 - p1), cross2(p2 - p1, q2 - p1)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def rollout(
    sim: Simulator,
    state: BatchState,
    elevator_rate: np.ndarray | None = None,
    kinematics: np.ndarray | None = None,
) -> RolloutResult:
    """Advance `state` in place, like `Simulator.rollout`, in the state's float type (no wake
    recording)."""
    gp, vpm, lay, dt = sim.glider, sim.vpm, sim.layout, sim.dt
    n = state.batch
    steps = kinematics.shape[-2] if kinematics is not None else np.shape(elevator_rate)[-1]
    u = np.broadcast_to(0.0 if elevator_rate is None else elevator_rate, (n, steps))
    ft = state.glider.dtype
    kinv = inverse_influence(lay).astype(ft)
    nb, n_pairs = vpm.bound_vortices, state.disturbance_active.shape[1]
    w0 = 2 * n_pairs
    slot = np.arange(state.vortices.shape[2])
    rows = np.arange(n)
    floor2 = lay.core_radius**2
    decay = ft.type(np.exp(-vpm.decay_rate * dt))
    xg, gb, vort, nw, dact = (
        state.glider,
        state.gamma_bound,
        state.vortices,
        state.wake_count,
        state.disturbance_active,
    )
    res = {
        k: np.zeros(shape, ft)
        for k, shape in {
            "traj": (n, steps + 1, NX),
            "force": (n, steps, 2),
            "moment": (n, steps),
            "alpha": (n, steps),
            "shed": (n, steps),
            "bound_circulation": (n, steps),
            "total_circulation": (n, steps),
            "impulse": (n, steps, 2),
        }.items()
    }
    for t in range(steps):
        if kinematics is not None:
            xg[:] = np.broadcast_to(kinematics, (n, steps, NX))[:, t]
        res["traj"][:, t] = xg
        th = xg[:, THETA]
        fwd = np.stack([np.cos(th), np.sin(th)], -1)
        e_t, normal = -fwd, np.stack([-np.sin(th), np.cos(th)], -1)
        w = xg[:, THETADOT]
        r_ref = xg[:, [X, Z]] - gp.wing_arm * fwd
        v_ref = xg[:, [XDOT, ZDOT]] + gp.wing_arm * w[:, None] * np.stack(
            [fwd[:, 1], -fwd[:, 0]], -1
        )
        r_le = r_ref - lay.reference * e_t
        a = th - np.arctan2(v_ref[:, 1], v_ref[:, 0])
        alpha = a - 2 * np.pi * np.floor((a + np.pi) / (2 * np.pi))
        f_w, m_w, shed = np.zeros((n, 2)), np.zeros(n), np.zeros(n, bool)

        if vpm.wing_model == "vpm":
            shed = np.abs(alpha) > vpm.alpha_crit
            vort[:, 2, w0:] *= decay
            free_total = vort[:, 2].sum(1)
            # No-through-flow at the collocation points plus Kelvin, Γ_S = 𝒦⁻¹ b.
            rc = on_plate(r_le, e_t, lay.collocation)
            v = free_velocity(rc, vort) - plate_velocity(rc, r_ref, v_ref, w)
            rhs = np.concatenate([-(v * normal[:, None]).sum(-1), -free_total[:, None]], 1)
            gam_s = np.einsum("bij,bj->bi", kinv[np.where(shed, SEPARATED, 0)], rhs)
            g_lev = gam_s[:, nb]
            # Shed LEV (where separated) and TEV into the next free wake slots.
            for mask, s_shed, g_shed in ((shed, lay.lev, g_lev), (None, lay.tev, gam_s[:, nb + 1])):
                sel = rows if mask is None else rows[mask]
                pos = r_le[sel] + s_shed * e_t[sel]
                vort[sel, 0, w0 + nw[sel]] = pos[:, 0]
                vort[sel, 1, w0 + nw[sel]] = pos[:, 1]
                vort[sel, 2, w0 + nw[sel]] = g_shed[sel]
                nw[sel] += 1
            # Unsteady Bernoulli loads at the bound vortices.
            rb = on_plate(r_le, e_t, lay.bound)
            v = free_velocity(rb, vort) - plate_velocity(rb, r_ref, v_ref, w)
            vt = (v * e_t[:, None]).sum(-1)
            g_new = gam_s[:, :nb]
            cum = np.cumsum(g_new - gb, axis=1)
            dp = gp.air_density * (g_new / lay.panel_length * vt + (cum + g_lev[:, None]) / dt)
            f = lay.panel_length * gp.span * dp
            f_w = f.sum(1)[:, None] * normal
            m_w = -(f * (lay.bound - lay.reference)).sum(1)
            gb[:] = g_new
            res["bound_circulation"][:, t] = g_new.sum(1)
            res["total_circulation"][:, t] = g_new.sum(1) + vort[:, 2].sum(1)
            imp_b = (g_new[..., None] * np.stack([rb[..., 1], -rb[..., 0]], -1)).sum(1)
            imp_f = (vort[:, 2, :, None] * np.stack([vort[:, 1], -vort[:, 0]], -1)).sum(1)
            res["impulse"][:, t] = imp_b + imp_f
            # Velocities of the free vortices, then the disturbance cut, then convection.
            pts = np.moveaxis(vort[:, :2], 1, 2)
            vel = free_velocity(pts, vort) + bound_velocity(pts, rb, g_new, floor2)
            q1 = r_le - 0.02 * gp.chord * normal
            q2 = q1 + gp.chord * e_t
            for q in range(n_pairs):
                old_a, old_b = pts[:, 2 * q], pts[:, 2 * q + 1]
                new_a, new_b = old_a + dt * vel[:, 2 * q], old_b + dt * vel[:, 2 * q + 1]
                mid_old, mid_new = 0.5 * (old_a + old_b), 0.5 * (new_a + new_b)
                cut = (dact[:, q] != 0) & (
                    segments_cross(new_a, new_b, q1, q2) | segments_cross(mid_old, mid_new, q1, q2)
                )
                dact[cut, q] = 0
                vort[cut, 2, 2 * q : 2 * q + 2] = 0.0
            live = slot[None, :] < (w0 + nw)[:, None]
            vort[:, :2] += np.where(live[:, None, :], np.moveaxis(vel, 2, 1) * dt, 0.0)
            # Merge the two oldest wake vortices while over N_w,max.
            while (over := nw > vpm.max_wake).any():
                m = rows[over]
                g0, g1 = vort[m, 2, w0], vort[m, 2, w0 + 1]
                wsum = np.abs(g0) + np.abs(g1)
                a0 = np.full(len(m), 0.5)
                if vpm.merge_rule == "weighted":
                    a0 = np.where(wsum > 0, np.abs(g0) / np.where(wsum > 0, wsum, 1.0), 0.5)
                vort[m, :2, w0] = (
                    a0[:, None] * vort[m, :2, w0] + (1 - a0)[:, None] * vort[m, :2, w0 + 1]
                )
                vort[m, 2, w0] = g0 + g1
                vort[m, :3, w0 + 1 : -1] = vort[m, :3, w0 + 2 :]
                vort[m, 2, w0 + nw[m] - 1] = 0.0
                nw[m] -= 1
        else:
            f_w = flat_plate_force(th, v_ref, gp.wing_area, gp.air_density)
        res["force"][:, t], res["moment"][:, t] = f_w, m_w
        res["alpha"][:, t], res["shed"][:, t] = alpha, shed
        if kinematics is None:
            xg[:] = glider_step(xg, u[:, t], f_w, m_w, gp, dt)
    res["traj"][:, steps] = xg
    res["shed"] = res["shed"].astype(np.int32)
    return RolloutResult(**res)
