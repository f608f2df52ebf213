"""Taichi kernel of the batched glider + VPM rollout: one launch advances B instances T steps.

Dimensions: B instances, T steps, N_b bound vortices, C = N_w,max + 2 wake slots,
D disturbance pairs (2D vortices), M = N_b + 2 surface unknowns. Floats follow the runtime's
default_fp (f32 to plan, f64 to validate). Each instance runs serially on one thread; the
outer loop is padded so that every Taichi task holds exactly one instance (DESIGN.md).

One step, in order (the state after it satisfies Kelvin exactly):
decay wake → no-through-flow + Kelvin solve → shed LEV/TEV into the wake → unsteady-Bernoulli
loads → glider step → convect wake and disturbances (wake + bound) → merge the oldest →
remove disturbance pairs that cross the chord.
"""

# No `from __future__ import annotations`: Taichi reads the annotations at decoration time.

import functools
import math

import taichi as ti

from .glider import NX, THETA, THETADOT, cross2, flat_plate_force, glider_step, plate_normal
from .glider import wing_kinematics as _wing_kinematics
from .model import induced_regularized, induced_singular

#: Taichi cuts a parallel loop into tasks of at least 512 iterations, so `for b in range(B)`
#: with B ≤ 512 would run on one thread: pad the loop so each task holds one instance.
TASK_PAD = 512


@ti.func
def vec2(a: ti.template(), i, j):
    return ti.Vector([a[i, j, 0], a[i, j, 1]])


@ti.func
def rot90(v):
    """ẑ × v."""
    return ti.Vector([-v[1], v[0]])


@ti.func
def free_velocity(
    b,
    r,
    wpos: ti.template(),
    wgam: ti.template(),
    nw,
    dpos: ti.template(),
    dgam: ti.template(),
    dact: ti.template(),
    rc4,
):
    """Velocity at r induced by the wake and active disturbance vortices (regularized)."""
    v = ti.Vector([0.0, 0.0])
    for j in range(nw):
        v += induced_regularized(r - vec2(wpos, b, j), wgam[b, j], rc4)
    for k in range(dact.shape[1]):
        if dact[b, k] != 0:
            for m in ti.static(range(2)):
                v += induced_regularized(r - vec2(dpos, b, 2 * k + m), dgam[b, 2 * k + m], rc4)
    return v


@ti.func
def bound_velocity(b, r, r_le, e_t, gam_b: ti.template(), p):
    """Velocity at r induced by the bound vortices (singular kernel, r² floored)."""
    v = ti.Vector([0.0, 0.0])
    for j in range(p.n_bound):
        rb = r_le + ((j + 0.5) * p.panel_length) * e_t
        v += induced_singular(r - rb, gam_b[b, j], p.bound_floor2)
    return v


@ti.func
def segments_cross(p1, p2, q1, q2):
    """True when segment p1p2 properly crosses segment q1q2."""
    d1 = cross2(q2 - q1, p1 - q1)
    d2 = cross2(q2 - q1, p2 - q1)
    d3 = cross2(p2 - p1, q1 - p1)
    d4 = cross2(p2 - p1, q2 - p1)
    return (d1 * d2 < 0) and (d3 * d4 < 0)


@ti.func
def wrap_angle(a):
    return a - 2.0 * math.pi * ti.floor((a + math.pi) / (2.0 * math.pi))


def rollout_kernel_for(fp) -> tuple:
    """The (Params struct, kernel) for Taichi float type `fp` (ti.f32 or ti.f64).

    Struct field types bind when the struct is made, so it is built per precision, after
    `ti.init`, rather than at import.
    """
    return _build(fp)


@functools.cache
def _build(fp):
    Params = ti.types.struct(
        dt=fp,
        mass=fp,
        inertia=fp,
        wing_area=fp,
        elevator_area=fp,
        wing_arm=fp,
        tail_arm=fp,
        elevator_arm=fp,
        chord=fp,
        span=fp,
        air_density=fp,
        gravity=fp,
        elevator_min=fp,
        elevator_max=fp,
        elevator_rate_max=fp,
        panel_length=fp,  # l_b
        lev_s=fp,  # LEV position along e_t from the LE (-δ)
        tev_s=fp,  # TEV position (c + δ)
        ref_s=fp,  # wing reference point
        rc4=fp,  # r_c⁴
        bound_floor2=fp,  # floor of r² in the singular kernel
        decay_factor=fp,  # e^{-γ Δt}
        alpha_crit=fp,
        cut_offset=fp,  # chord line offset against n for the disturbance cut (0.02 c)
        n_bound=ti.i32,
        max_wake=ti.i32,
    )

    @ti.kernel
    def rollout_kernel(
        p: Params,
        kinv: ti.types.ndarray(),  # (2, M, M) inverse influence, [attached, separated]
        xg: ti.types.ndarray(),  # (B, 7) glider state, in/out
        gam_b: ti.types.ndarray(),  # (B, N_b) Γ_B, in/out
        wpos: ti.types.ndarray(),  # (B, C, 2) wake positions, oldest first, in/out
        wgam: ti.types.ndarray(),  # (B, C) Γ_W, in/out
        wcount: ti.types.ndarray(),  # (B,) live wake particles, in/out
        dpos: ti.types.ndarray(),  # (B, 2D, 2) disturbance vortices, in/out
        dgam: ti.types.ndarray(),  # (B, 2D)
        dact: ti.types.ndarray(),  # (B, D) pair alive flags, in/out
        u: ti.types.ndarray(),  # (B, T) elevator rate commands [rad/s]
        kin: ti.types.ndarray(),  # (B, T, 7) prescribed glider states (prescribed mode only)
        traj: ti.types.ndarray(),  # (B, T+1, 7) out
        force: ti.types.ndarray(),  # (B, T, 2) wing force [N], world axes, out
        moment: ti.types.ndarray(),  # (B, T) wing moment about x_w [N m], nose-up, out
        alpha_out: ti.types.ndarray(),  # (B, T) wing angle of attack [rad], out
        shed_out: ti.types.ndarray(),  # (B, T) LEV shed flag, out
        circ: ti.types.ndarray(),  # (B, T, 2) [ΣΓ_B, Σ all Γ], out
        impulse: ti.types.ndarray(),  # (B, T, 2) Σ Γ_k (z_k, -x_k) per unit span, out
        snap_wpos: ti.types.ndarray(),  # (B, T, C, 2) wake after each step (record only)
        snap_wgam: ti.types.ndarray(),  # (B, T, C)
        snap_wcount: ti.types.ndarray(),  # (B, T)
        snap_dpos: ti.types.ndarray(),  # (B, T, 2D, 2)
        snap_dact: ti.types.ndarray(),  # (B, T, D)
        s_rhs: ti.types.ndarray(),  # (B, M) scratch: right-hand side
        s_gam: ti.types.ndarray(),  # (B, M) scratch: surface circulations
        s_vel: ti.types.ndarray(),  # (B, C + 2D, 2) scratch: particle velocities
        prescribed: ti.template(),
        vpm_wing: ti.template(),
        weighted_merge: ti.template(),
        record: ti.template(),
    ):
        n_inst = xg.shape[0]
        n_steps = u.shape[1]
        cap = wpos.shape[1]
        n_pairs = dact.shape[1]
        nb = p.n_bound
        for k in range(n_inst * TASK_PAD):
            if k % TASK_PAD == 0:
                b = k // TASK_PAD
                g = ti.Vector.zero(float, NX)
                for i in ti.static(range(NX)):
                    g[i] = xg[b, i]
                nw = wcount[b]
                for t in range(n_steps):
                    if ti.static(prescribed):
                        for i in ti.static(range(NX)):
                            g[i] = kin[b, t, i]
                    for i in ti.static(range(NX)):
                        traj[b, t, i] = g[i]
                    r_ref, v_ref, _ = _wing_kinematics(g, p.wing_arm)
                    w = g[THETADOT]
                    e_t = -ti.Vector([ti.cos(g[THETA]), ti.sin(g[THETA])])
                    n = plate_normal(g[THETA])
                    r_le = r_ref - p.ref_s * e_t
                    alpha = wrap_angle(g[THETA] - ti.atan2(v_ref[1], v_ref[0]))
                    f_w = ti.Vector([0.0, 0.0])
                    m_w = 0.0
                    shed = 0
                    if ti.static(vpm_wing):
                        if ti.abs(alpha) > p.alpha_crit:
                            shed = 1
                        for j in range(nw):
                            wgam[b, j] *= p.decay_factor
                        free_total = 0.0
                        for j in range(nw):
                            free_total += wgam[b, j]
                        for q in range(n_pairs):
                            if dact[b, q] != 0:
                                free_total += dgam[b, 2 * q] + dgam[b, 2 * q + 1]
                        # No-through-flow at each collocation point, ṽ = v_wake - v_plate.
                        for i in range(nb + 1):
                            r = r_le + (i * p.panel_length) * e_t
                            v = free_velocity(b, r, wpos, wgam, nw, dpos, dgam, dact, p.rc4)
                            v -= v_ref + w * rot90(r - r_ref)
                            s_rhs[b, i] = -v.dot(n)
                        s_rhs[b, nb + 1] = -free_total
                        for i in range(nb + 2):
                            acc = 0.0
                            for j in range(nb + 2):
                                acc += kinv[shed, i, j] * s_rhs[b, j]
                            s_gam[b, i] = acc
                        g_lev = s_gam[b, nb]
                        # Shed vortices join the wake now: they are part of the flow at time t.
                        if shed != 0:
                            r = r_le + p.lev_s * e_t
                            wpos[b, nw, 0] = r[0]
                            wpos[b, nw, 1] = r[1]
                            wgam[b, nw] = g_lev
                            nw += 1
                        r = r_le + p.tev_s * e_t
                        wpos[b, nw, 0] = r[0]
                        wpos[b, nw, 1] = r[1]
                        wgam[b, nw] = s_gam[b, nb + 1]
                        nw += 1
                        # Unsteady Bernoulli, Δp_i = ρ[Γ_i/l_b ṽ·e_t + ∂/∂t Σ_{j≤i} Γ_j + Γ_LEV/Δt].
                        cum = 0.0
                        imp = ti.Vector([0.0, 0.0])
                        bound_total = 0.0
                        for i in range(nb):
                            s_b = (i + 0.5) * p.panel_length
                            rb = r_le + s_b * e_t
                            v = free_velocity(b, rb, wpos, wgam, nw, dpos, dgam, dact, p.rc4)
                            v -= v_ref + w * rot90(rb - r_ref)
                            g_new = s_gam[b, i]
                            cum += g_new - gam_b[b, i]
                            dp = p.air_density * (
                                g_new / p.panel_length * v.dot(e_t) + (cum + g_lev) / p.dt
                            )
                            f = p.panel_length * p.span * dp
                            f_w += f * n
                            m_w -= f * (s_b - p.ref_s)  # nose-up positive
                            gam_b[b, i] = g_new
                            bound_total += g_new
                            imp += g_new * ti.Vector([rb[1], -rb[0]])
                        total = bound_total
                        for j in range(nw):
                            total += wgam[b, j]
                            imp += wgam[b, j] * ti.Vector([wpos[b, j, 1], -wpos[b, j, 0]])
                        for q in range(2 * n_pairs):
                            if dact[b, q // 2] != 0:
                                total += dgam[b, q]
                                imp += dgam[b, q] * ti.Vector([dpos[b, q, 1], -dpos[b, q, 0]])
                        circ[b, t, 0] = bound_total
                        circ[b, t, 1] = total
                        impulse[b, t, 0] = imp[0]
                        impulse[b, t, 1] = imp[1]
                    else:
                        f_w = flat_plate_force(g[THETA], v_ref, p.wing_area, p.air_density)
                    force[b, t, 0] = f_w[0]
                    force[b, t, 1] = f_w[1]
                    moment[b, t] = m_w
                    alpha_out[b, t] = alpha
                    shed_out[b, t] = shed
                    if ti.static(vpm_wing):
                        # Convect wake and disturbances with the flow at time t (Euler).
                        for j in range(nw):
                            r = vec2(wpos, b, j)
                            v = free_velocity(b, r, wpos, wgam, nw, dpos, dgam, dact, p.rc4)
                            v += bound_velocity(b, r, r_le, e_t, gam_b, p)
                            s_vel[b, j, 0] = v[0]
                            s_vel[b, j, 1] = v[1]
                        for q in range(2 * n_pairs):
                            if dact[b, q // 2] != 0:
                                r = vec2(dpos, b, q)
                                v = free_velocity(b, r, wpos, wgam, nw, dpos, dgam, dact, p.rc4)
                                v += bound_velocity(b, r, r_le, e_t, gam_b, p)
                                s_vel[b, cap + q, 0] = v[0]
                                s_vel[b, cap + q, 1] = v[1]
                        for j in range(nw):
                            for c in ti.static(range(2)):
                                wpos[b, j, c] += s_vel[b, j, c] * p.dt
                        # Merge the two oldest while over N_w,max: slot 0 accumulates.
                        while nw > p.max_wake:
                            g0 = wgam[b, 0]
                            g1 = wgam[b, 1]
                            a0 = 0.5
                            if ti.static(weighted_merge):
                                wsum = ti.abs(g0) + ti.abs(g1)
                                if wsum > 0:
                                    a0 = ti.abs(g0) / wsum
                            for c in ti.static(range(2)):
                                wpos[b, 0, c] = a0 * wpos[b, 0, c] + (1.0 - a0) * wpos[b, 1, c]
                            wgam[b, 0] = g0 + g1
                            for j in range(1, nw - 1):
                                wgam[b, j] = wgam[b, j + 1]
                                for c in ti.static(range(2)):
                                    wpos[b, j, c] = wpos[b, j + 1, c]
                            nw -= 1
                        # A pair dies when it, or its midpoint's path, crosses the offset chord.
                        q1 = r_le - p.cut_offset * n
                        q2 = q1 + p.chord * e_t
                        for q in range(n_pairs):
                            if dact[b, q] != 0:
                                a_old = vec2(dpos, b, 2 * q)
                                b_old = vec2(dpos, b, 2 * q + 1)
                                for c in ti.static(range(2)):
                                    for m in ti.static(range(2)):
                                        dpos[b, 2 * q + m, c] += s_vel[b, cap + 2 * q + m, c] * p.dt
                                a_new = vec2(dpos, b, 2 * q)
                                b_new = vec2(dpos, b, 2 * q + 1)
                                mid_old = 0.5 * (a_old + b_old)
                                mid_new = 0.5 * (a_new + b_new)
                                if segments_cross(a_new, b_new, q1, q2) or segments_cross(
                                    mid_old, mid_new, q1, q2
                                ):
                                    dact[b, q] = 0
                    if ti.static(not prescribed):
                        g = glider_step(g, u[b, t], f_w, m_w, p, p.dt)
                    if ti.static(record):
                        snap_wcount[b, t] = nw
                        for j in range(nw):
                            snap_wgam[b, t, j] = wgam[b, j]
                            for c in ti.static(range(2)):
                                snap_wpos[b, t, j, c] = wpos[b, j, c]
                        for q in range(2 * n_pairs):
                            for c in ti.static(range(2)):
                                snap_dpos[b, t, q, c] = dpos[b, q, c]
                        for q in range(n_pairs):
                            snap_dact[b, t, q] = dact[b, q]
                for i in ti.static(range(NX)):
                    traj[b, n_steps, i] = g[i]
                    xg[b, i] = g[i]
                wcount[b] = nw

    return Params, rollout_kernel
