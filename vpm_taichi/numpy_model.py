"""The readable reference of the model: one glider + VPM step in plain vectorized NumPy.

Same state (`BatchState`), same step order and same physics as the Taichi kernel in
`rollout_kernels.py`, written for reading rather than speed: every instance and every vortex
at once through broadcasting. The tests cross-check the kernel against it in float64, and
`vpm bench` times it as the baseline the kernel's speed-up is measured against. Its field
helpers are production code too: the SITL's pressure sensor (`free_velocity`) and the flight
replay (`elevator_force`).
"""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np

from .glider import NX, PHI, THETA, THETADOT, XDOT, ZDOT, GliderParams, X, Z
from .model import lesp_critical
from .rollout import BatchState, RolloutResult, Simulator, free_slots
from .rollout_kernels import (
    COMPACT_PER_STEP,
    COMPACT_REACH,
    MAX_ENCOUNTER,
    MAX_SUBSTEPS,
    PAIR_AGE,
    PAIR_DRIFT_X,
    PAIR_FADE,
    PAIR_GAMMA,
    PAIR_IMPOSED,
    SUBSTEP_FRACTION,
)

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


def bound_velocity(points, bound, gamma, core4, floor2, smoothed):
    """Velocity (B, N, 2) at free vortices (B, N, 2) from the bound vortices at bound
    (B, N_b, 2): where `smoothed` (N,) (the disturbance slots) regularized by each target's
    core core4 = r_c⁴ (B, N), elsewhere the singular kernel with r² floored at floor2."""
    d = points[:, :, None, :] - bound[:, None, :, :]
    r2 = (d * d).sum(-1)
    denom = np.where(
        smoothed[None, :, None], np.sqrt(core4[:, :, None] + r2 * r2), np.maximum(r2, floor2)
    )
    f = gamma[:, None, :] / denom
    return (f[..., None] * rot90(d)).sum(2) * INV_2PI


def unit_velocity(points: np.ndarray, sources: np.ndarray, core4: float | None) -> np.ndarray:
    """Velocity (B, N, S, 2) at points (B, N, 2) of unit vortices at sources (B, S, 2),
    regularized with core4 = r_c⁴ or singular (None)."""
    d = points[:, :, None, :] - sources[:, None, :, :]
    r2 = (d * d).sum(-1)
    denom = r2 if core4 is None else np.sqrt(core4 + r2 * r2)
    return rot90(d) / denom[..., None] * INV_2PI


def surface_system(rc, rb, pos_lev, pos_tev, normal, core4) -> np.ndarray:
    """The full system 𝒦 (B, M, M) in world coordinates: rows the no-through-flow at the
    collocation points rc (B, N_c, 2) and Kelvin; columns the bound vortices rb (B, N_b, 2)
    (singular), the LEV and the TEV at pos_lev, pos_tev (B, 2) (regularized)."""
    n = normal[:, None, None, :]
    cols = [(unit_velocity(rc, rb, None) * n).sum(-1)]
    for pos in (pos_lev, pos_tev):
        cols.append((unit_velocity(rc, pos[:, None, :], core4) * n).sum(-1))
    k = np.concatenate(cols, axis=2)
    return np.concatenate([k, np.ones((k.shape[0], 1, k.shape[2]))], axis=1)


def with_row0(k: np.ndarray, rhs: np.ndarray, row0: np.ndarray, rhs0: np.ndarray):
    """𝒦 and b with row 0 replaced by the unit row `row0` (B,) (an unknown's index: the
    LEV's forces Γ_LEV = 0, i.e. attached flow; Γ_b1's prescribes the LE suction) where
    row0 ≥ 0, with right-hand side rhs0 there."""
    k, rhs = k.copy(), rhs.copy()
    sel = np.where(row0 >= 0)[0]
    k[sel, 0] = 0.0
    k[sel, 0, row0[sel]] = 1.0
    rhs[sel, 0] = rhs0[sel]
    return k, rhs


def solve_surface(k_moved, k_base, rhs, row0, rhs0, min_det_ratio):
    """Γ (B, M) of the system with the shed vortices moved, or at the fixed offsets where
    moving them makes it near-singular (|det 𝒦 / det 𝒦₀| < min_det_ratio; None: never),
    and which instances kept the moved positions (B,)."""
    km, b = with_row0(k_moved, rhs, row0, rhs0)
    gam = np.linalg.solve(km, b[..., None])[..., 0]
    moved = np.ones(len(rhs), bool)
    if min_det_ratio is not None:
        kb, _ = with_row0(k_base, rhs, row0, rhs0)
        moved = np.abs(np.linalg.det(km) / np.linalg.det(kb)) >= min_det_ratio
        back = ~moved  # only these fall back to the fixed offsets
        if back.any():
            gam[back] = np.linalg.solve(kb[back], b[back, :, None])[..., 0]
    return gam, moved


def lev_direction(v_le: np.ndarray, normal: np.ndarray, min_angle: float) -> np.ndarray:
    """Unit direction (B, 2) of the flow past the LE, turned at least `min_angle` off the
    chord line towards the side it leaves to."""
    speed = np.linalg.norm(v_le, axis=-1, keepdims=True)
    dirv = v_le / np.maximum(speed, 1e-12)
    h = (dirv * normal).sum(-1, keepdims=True)
    tang = dirv - h * normal
    tang = tang / np.maximum(np.linalg.norm(tang, axis=-1, keepdims=True), 1e-12)
    side = np.where(h >= 0, 1.0, -1.0)
    sin_min = np.sin(min_angle)
    turned = np.sqrt(1 - sin_min**2) * tang + side * sin_min * normal
    return np.where(np.abs(h) < sin_min, turned, dirv)


def disturbance_velocity(x, tau, src, src_vel, gamma, core4):
    """Velocity (B, N, 2) at x (B, N, 2) of the disturbance vortices src (B, S, 2) moved by
    tau (B, N) times their velocity src_vel, and the squared distances (core² added) to each
    (B, N, S)."""
    d = x[:, :, None, :] - (src[:, None] + tau[:, :, None, None] * src_vel[:, None])
    r2 = (d * d).sum(-1)
    f = gamma[:, None, :] / np.sqrt(core4[:, None, :] + r2 * r2)
    return (f[..., None] * rot90(d)).sum(2) * INV_2PI, r2 + np.sqrt(core4)[:, None]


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
    """Glider step (paper §III-B), as `glider.glider_step`, for (B, 7) states: x, z by the
    step's mean velocity, θ by the new one."""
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
    out[:, X] += 0.5 * (xg[:, XDOT] + out[:, XDOT]) * dt
    out[:, Z] += 0.5 * (xg[:, ZDOT] + out[:, ZDOT]) * dt
    out[:, THETA] += out[:, THETADOT] * dt
    out[:, PHI] = phi_next
    return out


def segments_cross(p1, p2, q1, q2) -> np.ndarray:
    d1, d2 = cross2(q2 - q1, p1 - q1), cross2(q2 - q1, p2 - q1)
    d3, d4 = cross2(p2 - p1, q1 - p1), cross2(p2 - p1, q2 - p1)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def encounter_substeps(sim: Simulator, state: BatchState) -> np.ndarray:
    """Sub-steps (B,) of the coming step, as the kernel's `encounter_substeps`."""
    gp, lay, dt = sim.glider_params, sim.layout, sim.dt
    xg, vort, pairs = state.glider, state.vortices, state.pairs
    th, w = xg[:, THETA], xg[:, THETADOT]
    fwd = np.stack([np.cos(th), np.sin(th)], -1)
    r_ref = xg[:, [X, Z]] - gp.wing_arm * fwd
    v_ref = xg[:, [XDOT, ZDOT]] + gp.wing_arm * w[:, None] * np.stack([fwd[:, 1], -fwd[:, 0]], -1)
    r_mid = r_ref - (0.5 * gp.chord - lay.reference) * fwd
    e_t = -fwd
    v_w = np.linalg.norm(v_ref, axis=-1)
    step = sim.vpm.encounter_step_chords * gp.chord
    n_sub = np.ones(state.batch, int)
    for q in range(state.disturbance_active.shape[1]):
        # After a cut: until the pair has faded and the wing has flown encounter_wake further.
        age = pairs[:, q, PAIR_AGE]
        after = np.maximum(pairs[:, q, PAIR_FADE], 0.0) + (
            sim.vpm.encounter_wake_chords * gp.chord / np.maximum(v_w, 1e-6)
        )
        n = np.minimum(np.ceil(v_w * dt / step), MAX_ENCOUNTER)
        n_sub = np.where((age >= 0) & (age < after), np.maximum(n_sub, n), n_sub)
        a, c = vort[:, :2, 2 * q], vort[:, :2, 2 * q + 1]
        sep = np.maximum(np.linalg.norm(a - c, axis=-1), 1e-6)
        speed = np.linalg.norm(pairs[:, q, PAIR_DRIFT_X : PAIR_DRIFT_X + 2] - v_ref, axis=-1)
        speed = speed + 0.5 * gp.chord * np.abs(w)
        induced = np.abs(vort[:, 2, 2 * q]) / (2 * np.pi * sep)
        speed = speed + np.where(pairs[:, q, PAIR_IMPOSED] == 0, induced, 0.0)
        travel = speed * dt
        n = np.minimum(np.ceil(travel / step), MAX_ENCOUNTER)
        for k, r in enumerate((a, c)):
            # Distance to the nearest point of the chord.
            along = np.clip(((r - r_mid) * e_t).sum(-1), -0.5 * gp.chord, 0.5 * gp.chord)
            dist = np.linalg.norm(r - r_mid - along[:, None] * e_t, axis=-1)
            reach = (
                sim.vpm.encounter_reach_chords * gp.chord
                + travel
                + np.sqrt(np.sqrt(vort[:, 3, 2 * q + k]))
            )
            near = (state.disturbance_active[:, q] != 0) & (dist < reach)
            n_sub = np.where(near, np.maximum(n_sub, n), n_sub)
    return n_sub.astype(int)


def _step(
    sim: Simulator, state: BatchState, h: float, decay, lesp: float, wake_limit, compact=None
) -> dict:
    """One model step of length h of every instance in `state` (in place, without the glider
    step): the loads and the circulation outputs. Merges the wake down to `wake_limit` (per
    instance), then where `compact` (B,) is set compacts it (`compact_wake`)."""
    gp, vpm, lay = sim.glider_params, sim.vpm, sim.layout
    n = state.batch
    nb, n_pairs = vpm.bound_vortices, state.disturbance_active.shape[1]
    w0 = 2 * n_pairs
    slot = np.arange(state.vortices.shape[2])
    rows = np.arange(n)
    core4 = lay.core_radius**4
    xg, gb, vort, nw, dact, pairs = (
        state.glider,
        state.gamma_bound,
        state.vortices,
        state.wake_count,
        state.disturbance_active,
        state.pairs,
    )
    ft = xg.dtype
    out = {
        "bound_circulation": np.zeros(n, ft),
        "total_circulation": np.zeros(n, ft),
        "impulse": np.zeros((n, 2), ft),
    }
    th = xg[:, THETA]
    fwd = np.stack([np.cos(th), np.sin(th)], -1)
    e_t, normal = -fwd, np.stack([-np.sin(th), np.cos(th)], -1)
    w = xg[:, THETADOT]
    r_ref = xg[:, [X, Z]] - gp.wing_arm * fwd
    v_ref = xg[:, [XDOT, ZDOT]] + gp.wing_arm * w[:, None] * np.stack([fwd[:, 1], -fwd[:, 0]], -1)
    r_le = r_ref - lay.reference * e_t
    a = th - np.arctan2(v_ref[:, 1], v_ref[:, 0])
    alpha = a - 2 * np.pi * np.floor((a + np.pi) / (2 * np.pi))
    f_w, m_w, shed = np.zeros((n, 2)), np.zeros(n), np.zeros(n, bool)

    if vpm.wing_model == "vpm":
        # The kernel's stages (`rollout_kernels`), by name. decay_wake:
        vort[:, 2, w0:] *= decay
        free_total = vort[:, 2].sum(1)
        # plate_velocities: no-through-flow at the collocation points plus Kelvin.
        rc = on_plate(r_le, e_t, lay.collocation)
        v = free_velocity(rc, vort) - plate_velocity(rc, r_ref, v_ref, w)
        rhs = np.concatenate([-(v * normal[:, None]).sum(-1), -free_total[:, None]], 1)
        # shed_positions: along the chord's extension, fixed, or a fraction of the flow's
        # travel past the edge over the step.
        base_lev = r_le + lay.lev * e_t
        base_tev = r_le + lay.tev * e_t
        pos_lev, pos_tev, thr = base_lev, base_tev, None
        if vpm.shed_offset == "convective":
            frac, c = vpm.shed_fraction * h, gp.chord
            lo, hi = vpm.shed_floor_chords * c, vpm.shed_cap_chords * c
            travel = frac * np.linalg.norm(v[:, [0, -1]], axis=-1)
            d_lev, d_tev = np.clip(travel, lo, hi).T
            pos_lev = r_le + d_lev[:, None] * lev_direction(v[:, 0], normal, vpm.lev_min_angle)
            pos_tev = r_le + (c + d_tev)[:, None] * e_t
            thr = vpm.min_det_ratio
        rb = on_plate(r_le, e_t, lay.bound)
        k_sys = surface_system(rc, rb, pos_lev, pos_tev, normal, core4)
        k_base = surface_system(rc, rb, base_lev, base_tev, normal, core4)
        # solve:
        no_lev = np.full(n, nb)  # row 0 → Γ_LEV = 0
        if vpm.lev_criterion == "alpha":
            shed = np.abs(alpha) > vpm.alpha_crit
            row0 = np.where(shed, -1, no_lev)
            gam_s, moved = solve_surface(k_sys, k_base, rhs, row0, np.zeros(n), thr)
        else:
            gam_s, moved = solve_surface(k_sys, k_base, rhs, no_lev, np.zeros(n), thr)
            g_crit = lesp * np.linalg.norm(v_ref, axis=-1) * lay.panel_length
            shed = np.abs(gam_s[:, 0]) > g_crit
            held, moved_s = solve_surface(
                k_sys, k_base, rhs, np.zeros(n, int), np.sign(gam_s[:, 0]) * g_crit, thr
            )
            gam_s = np.where(shed[:, None], held, gam_s)
            moved = np.where(shed, moved_s, moved)
        pos_lev = np.where(moved[:, None], pos_lev, base_lev)
        pos_tev = np.where(moved[:, None], pos_tev, base_tev)
        g_lev = gam_s[:, nb]
        # Shed LEV (where separated) and TEV into the next free wake slots.
        for mask, pos_shed, g_shed in (
            (shed, pos_lev, g_lev),
            (None, pos_tev, gam_s[:, nb + 1]),
        ):
            sel = rows if mask is None else rows[mask]
            pos = pos_shed[sel]
            vort[sel, 0, w0 + nw[sel]] = pos[:, 0]
            vort[sel, 1, w0 + nw[sel]] = pos[:, 1]
            vort[sel, 2, w0 + nw[sel]] = g_shed[sel]
            nw[sel] += 1
        # bernoulli_loads: unsteady Bernoulli at the bound vortices.
        v = free_velocity(rb, vort) - plate_velocity(rb, r_ref, v_ref, w)
        vt = (v * e_t[:, None]).sum(-1)
        g_new = gam_s[:, :nb]
        cum = np.cumsum(g_new - gb, axis=1)
        dp = gp.air_density * (g_new / lay.panel_length * vt + (cum + g_lev[:, None]) / h)
        f = lay.panel_length * gp.span * dp
        f_w = f.sum(1)[:, None] * normal
        m_w = -(f * (lay.bound - lay.reference)).sum(1)
        gb[:] = g_new
        out["bound_circulation"] = g_new.sum(1)
        out["total_circulation"] = g_new.sum(1) + vort[:, 2].sum(1)
        imp_b = (g_new[..., None] * np.stack([rb[..., 1], -rb[..., 0]], -1)).sum(1)
        imp_f = (vort[:, 2, :, None] * np.stack([vort[:, 1], -vort[:, 0]], -1)).sum(1)
        out["impulse"] = imp_b + imp_f
        # vortex_velocities (plus a pair's drift), cut_pairs (the cut and fade of the
        # disturbance pairs), then convect.
        pts = np.moveaxis(vort[:, :2], 1, 2)
        vel = free_velocity(pts, vort) + bound_velocity(
            pts, rb, g_new, vort[:, 3], lay.core_radius**2, slot < w0
        )
        drift = np.repeat(pairs[:, :, PAIR_DRIFT_X : PAIR_DRIFT_X + 2], 2, axis=1)
        imposed = np.repeat(pairs[:, :, PAIR_IMPOSED], 2, axis=1)[..., None] != 0
        vel[:, :w0] = np.where(imposed, drift, vel[:, :w0] + drift)
        q1 = r_le - sim.vpm.cut_offset_chords * gp.chord * normal
        q2 = q1 + gp.chord * e_t
        for q in range(n_pairs):
            old_a, old_b = pts[:, 2 * q], pts[:, 2 * q + 1]
            new_a, new_b = old_a + h * vel[:, 2 * q], old_b + h * vel[:, 2 * q + 1]
            mid_old, mid_new = 0.5 * (old_a + old_b), 0.5 * (new_a + new_b)
            crossed = segments_cross(new_a, new_b, q1, q2) | segments_cross(
                mid_old, mid_new, q1, q2
            )
            live_q = dact[:, q] != 0
            age = pairs[:, q, PAIR_AGE]
            crossed &= pairs[:, q, PAIR_FADE] >= 0
            h_old = ((mid_old - q1) * normal).sum(-1)
            h_new = ((mid_new - q1) * normal).sum(-1)
            same = h_old == h_new
            lam = np.where(same, 1.0, np.clip(h_old / np.where(same, 1.0, h_old - h_new), 0, 1))
            age = np.where(age >= 0, age + h, np.where(crossed, (1.0 - lam) * h, age))
            # A removed pair ages on (for the sub-steps after the encounter).
            old = pairs[:, q, PAIR_AGE]
            pairs[:, q, PAIR_AGE] = np.where(live_q, age, np.where(old >= 0, old + h, old))
            cut = live_q & (age >= 0)
            fade = pairs[:, q, PAIR_FADE]
            left = np.where(fade > 0, np.maximum(0.0, 1.0 - age / np.where(fade > 0, fade, 1)), 0)
            g_left = left * pairs[:, q, PAIR_GAMMA]
            vort[cut, 2, 2 * q] = g_left[cut]
            vort[cut, 2, 2 * q + 1] = -g_left[cut]
            dact[cut & (left <= 0), q] = 0
        live = slot[None, :] < (w0 + nw)[:, None]
        new_pts = pts + np.where(live[..., None], vel * h, 0.0)
        # Wake vortices near a live disturbance vortex: midpoint sub-steps through its field.
        if w0 > 0:
            src = (pts[:, :w0], vel[:, :w0], vort[:, 2, :w0], vort[:, 3, :w0])

            wake = live & (slot[None, :] >= w0) & (dact != 0).any(1)[:, None]
            v_dist, near2 = disturbance_velocity(pts, np.zeros(pts.shape[:2]), *src)
            near2 = np.where(src[2][:, None, :] != 0, near2, np.inf).min(-1)
            ratio = np.sqrt((v_dist * v_dist).sum(-1) * h * h / near2) / SUBSTEP_FRACTION
            n_sub = np.where(wake, np.minimum(np.ceil(ratio), MAX_SUBSTEPS), 1).astype(int)
            sub = n_sub > 1
            if sub.any():
                v_rest = vel - v_dist
                hs = h / n_sub
                pos = pts.copy()
                for k in range(n_sub.max()):
                    on = (k < n_sub) & sub
                    v1, _ = disturbance_velocity(pos, k * hs, *src)
                    mid = pos + 0.5 * hs[..., None] * (v_rest + v1)
                    v2, _ = disturbance_velocity(mid, (k + 0.5) * hs, *src)
                    pos = np.where(on[..., None], pos + hs[..., None] * (v_rest + v2), pos)
                new_pts = np.where(sub[..., None], pos, new_pts)
        vort[:, :2] = np.moveaxis(new_pts, 2, 1)
        # merge_oldest: the two oldest wake vortices while over N_w,max (plus the encounter
        # reserve).
        while (over := nw > wake_limit).any():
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
        for i in np.flatnonzero(compact) if compact is not None else ():
            target = max(vpm.max_wake, int(nw[i]) - COMPACT_PER_STEP)
            nw[i] = compact_wake(vort[i], w0, int(nw[i]), target, r_ref[i], vpm.merge_rule)
    else:
        f_w = flat_plate_force(th, v_ref, gp.wing_area, gp.air_density)
    out.update(force=f_w, moment=m_w, alpha=alpha, shed=shed)
    return out


def compact_wake(vort: np.ndarray, w0: int, nw: int, limit: int, r_ref, rule: str) -> int:
    """`rollout_kernels.compact_wake` for one instance's vortices (4, P), in place: while
    over `limit`, merge the same-sign pair at most COMPACT_REACH slots apart of least
    Spalart cost |Γ_jΓ_k| / |Γ_j + Γ_k| · d² / r³. Returns N_w."""
    while nw > limit:
        best, pick = 0.0, None
        last = w0 + nw - 1
        for j in range(w0, last):
            gj = vort[2, j]
            for k in range(j + 1, min(j + COMPACT_REACH, last) + 1):
                gk = vort[2, k]
                if gj * gk < 0.0:
                    continue
                a0 = _merge_weight(gj, gk, rule)
                d = vort[:2, j] - vort[:2, k]
                c = vort[:2, k] + a0 * d - r_ref
                r2 = c[0] * c[0] + c[1] * c[1]
                den = max(abs(gj + gk) * r2 * np.sqrt(r2), 1e-30)
                cost = abs(gj * gk) * (d[0] * d[0] + d[1] * d[1]) / den
                if pick is None or cost < best:
                    best, pick = cost, (j, k)
        if pick is None:
            break
        j, k = pick
        a0 = _merge_weight(vort[2, j], vort[2, k], rule)
        vort[:2, j] = a0 * vort[:2, j] + (1 - a0) * vort[:2, k]
        vort[2, j] += vort[2, k]
        vort[:3, k:last] = vort[:3, k + 1 : last + 1]
        vort[2, last] = 0.0
        nw -= 1
    return nw


def _merge_weight(g0: float, g1: float, rule: str) -> float:
    wsum = abs(g0) + abs(g1)
    return abs(g0) / wsum if rule == "weighted" and wsum > 0 else 0.5


def rollout(
    sim: Simulator,
    state: BatchState,
    elevator_rate: np.ndarray | None = None,
    kinematics: np.ndarray | None = None,
) -> RolloutResult:
    """Advance `state` in place, like `Simulator.rollout`, in the state's float type (no wake
    recording). Instances meeting a ring take the step in sub-steps, grouped by their count."""
    gp, vpm, dt = sim.glider_params, sim.vpm, sim.dt
    n = state.batch
    steps = kinematics.shape[-2] if kinematics is not None else np.shape(elevator_rate)[-1]
    u = np.broadcast_to(0.0 if elevator_rate is None else elevator_rate, (n, steps))
    ft = state.glider.dtype
    lesp = lesp_critical(sim.layout, vpm.alpha_crit)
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
    names = [f.name for f in fields(BatchState)]
    base_slots = free_slots(replace(vpm, encounter_reserve=0))
    for t in range(steps):
        if kinematics is not None:
            state.glider[:] = np.broadcast_to(kinematics, (n, steps, NX))[:, t]
        res["traj"][:, t] = state.glider
        n_sub = np.ones(n, int)
        if vpm.wing_model == "vpm":
            n_sub = encounter_substeps(sim, state)
        for k in np.unique(n_sub):
            idx = np.where(n_sub == k)[0]
            # The encounter reserve's slots only while this step can fill them (the rest hold
            # Γ = 0 and add nothing): kept always, they would multiply every step's pair work.
            # Otherwise the layout without the reserve, so the `vpm bench` baseline is as before.
            used = 2 * state.disturbance_active.shape[1] + int(state.wake_count[idx].max())
            slots = min(state.vortices.shape[2], max(base_slots, used + 2 * int(k)))
            sub = BatchState(
                **{
                    name: state.vortices[idx, :, :slots]
                    if name == "vortices"
                    else getattr(state, name)[idx].copy()
                    for name in names
                }
            )
            h = dt / k
            decay = ft.type(np.exp(-vpm.decay_rate * h))
            g_start = sub.glider.copy()
            acc = {"force": 0.0, "moment": 0.0}
            for j in range(k):
                if kinematics is not None:
                    for i, rate in ((X, XDOT), (Z, ZDOT), (THETA, THETADOT)):
                        sub.glider[:, i] = g_start[:, i] + j * h * g_start[:, rate]
                limit = np.full(len(idx), vpm.max_wake + (vpm.encounter_reserve if k > 1 else 0))
                compact = None
                if k == 1:  # after an encounter: back to N_w,max by `compact_wake`
                    compact = sub.wake_count > vpm.max_wake
                    limit = np.where(compact, sub.wake_count, limit)
                o = _step(sim, sub, h, decay, lesp, limit, compact)
                acc["force"] = acc["force"] + o["force"]
                acc["moment"] = acc["moment"] + o["moment"]
                if j == 0:
                    res["alpha"][idx, t], shed = o["alpha"], o["shed"]
                shed = shed | o["shed"]
                if kinematics is None:
                    sub.glider[:] = glider_step(
                        sub.glider, u[idx, t], o["force"], o["moment"], gp, h
                    )
            if kinematics is not None:
                sub.glider[:] = g_start
            for name in names:
                if name == "vortices":
                    state.vortices[idx, :, :slots] = sub.vortices
                else:
                    getattr(state, name)[idx] = getattr(sub, name)
            res["force"][idx, t] = acc["force"] / k
            res["moment"][idx, t] = acc["moment"] / k
            res["shed"][idx, t] = shed
            for name in ("bound_circulation", "total_circulation", "impulse"):
                res[name][idx, t] = o[name]
    res["traj"][:, steps] = state.glider
    res["shed"] = res["shed"].astype(np.int32)
    return RolloutResult(**res)
