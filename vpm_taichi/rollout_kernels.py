"""Taichi kernel of the batched glider + VPM rollout: one launch advances B instances T steps.

Dimensions: B instances, T steps, N_b bound vortices, D disturbance pairs, C = N_w,max + 2
wake slots, P ≥ 2D + C free-vortex slots (a multiple of LANES), M = N_b + 2 surface unknowns.
Free vortices are stored structure-of-arrays, (B, 4, P) rows x, z, Γ and r_c⁴ (each
vortex's core: the wake's, or the disturbance ring's): slots [0, 2D) hold
the disturbance pairs (pair q at 2q, 2q+1; Γ = 0 once removed), slots [2D, 2D + N_w) the
wake, oldest first, and every slot past the live ones holds Γ = 0. Each pair also has a row
of `pairs` (B, D, 6): its drift velocity (x, z), its strength Γ₀, the time since it was cut
by the wing (< 0: not cut), the time over which a cut pair fades out (< 0: never cut) and
whether its velocity is imposed (1: it moves at the drift alone) or induced (0: drift
added). The pair loops are then branch-free gathers over contiguous memory, which LLVM
vectorizes. Floats follow the runtime's default_fp (f32 to plan, f64 to validate). Each
instance runs serially on one thread; the outer loop is padded so that every Taichi task holds
exactly one instance.

One step, in order (the state after it satisfies Kelvin exactly), each a `@ti.func` stage:
decay the wake (`decay_wake`) → the plate's wake gather (`plate_velocities`) → place the shed
vortices (`shed_positions`) → no-through-flow + Kelvin solve (`solve`) → shed LEV/TEV into the
wake → unsteady-Bernoulli loads (`bernoulli_loads`) → velocities of all free vortices (free +
bound + drift, `vortex_velocities`) → cut and fade disturbance pairs that cross the chord
(`cut_pairs`) → convect (Euler; sub-stepped near a disturbance vortex, `convect`) → merge
the two oldest wake vortices (`merge_oldest`; after an encounter, `compact_wake`) → glider
step (`glider.glider_step`). Each is called once: a second inlined copy of a stage slows the
whole step.

Shed positions (`convective_shed`): the vortex shed in a step stands for the sheet that left
the edge during it, as long as the flow's travel past the edge, Δt·ṽ_edge (ṽ = free-vortex
velocity − plate velocity at the edge). It sits at `shed_fraction` of that travel downstream
of the edge (Katz & Plotkin: 0.2–0.3), at least `shed_floor` away. Only the LEV and TEV
columns of the influence matrix move with it: the constant inverse 𝒦₀⁻¹ (shed vortices at the
fixed offsets) is corrected by the Woodbury identity for a rank-2 column update,
Γ = x₀ − Z S⁻¹ x₀[LEV, TEV], x₀ = 𝒦₀⁻¹b, Z = 𝒦₀⁻¹ΔC, S = I + Z[LEV, TEV] (2×2), about
3 (N_b + 2)² multiply-adds a step. Otherwise the paper's fixed offsets ±δ along e_t.

A ring meeting the wing takes the whole step in sub-steps (`encounter_substeps`): while a
ring vortex is within `encounter_reach` of the chord (plus its core and a step's closing), and
after a cut until the ring has faded and the wing has flown `encounter_wake` further, as many
as keep the closing (or the wing's travel past its near wake) under `encounter_step`. Each
sub-step sheds, so the wake may then hold `encounter_reserve` vortices over N_w,max; after it
`compact_wake` merges it back, a few least-cost merges a step (folding the reserve into the
oldest vortex at once kept only the last chord of wake resolved: a 19% lift dip). Every part
depends on physical distance and time, not on Δt: README "the ring's impulse" has the
measurements that made each necessary.

Near a disturbance vortex the flow turns on the scale of its core, far shorter than one step's
travel at the planner's Δt: a wake vortex whose step would exceed `SUBSTEP_FRACTION` of its
distance to the nearest disturbance vortex (core included) is advanced in up to
`MAX_SUBSTEPS` midpoint sub-steps through the disturbance's field (its vortices moving
linearly over the step), the rest of its velocity held at the step's value.
"""

# No `from __future__ import annotations`: Taichi reads the annotations at decoration time.

import functools
import math

import taichi as ti

from .glider import (
    NX,
    THETA,
    THETADOT,
    XDOT,
    ZDOT,
    X,
    Z,
    clamp,
    cross2,
    flat_plate_force,
    glider_step,
    plate_normal,
)
from .glider import wing_kinematics as _wing_kinematics
from .model import ATTACHED, SEPARATED, SUCTION
from .pair_kernel import PairKernel, pair_func
from .pair_kernel import resolve as resolve_pair

#: On the CPU Taichi cuts a parallel loop into tasks of at least 512 iterations, so
#: `for b in range(B)` with B ≤ 512 would run on one thread: pad the loop so each task holds
#: one instance. GPUs take the plain loop (pad 1).
CPU_TASK_PAD = 512
#: Gather loops run to a multiple of this many slots: the slots past the live ones hold Γ = 0,
#: so the extra pairs add exactly zero while the vectorized loop body covers the whole range.
LANES = 32
#: Up to this many sources past a LANES multiple are gathered one by one instead of padded.
TAIL_ALONE = 4
INV_2PI = 1.0 / (2.0 * math.pi)
#: A wake vortex is sub-stepped when its step exceeds this fraction of its distance to the
#: nearest disturbance vortex; at most this many sub-steps.
SUBSTEP_FRACTION = 0.2
MAX_SUBSTEPS = 64
#: After an encounter the wake merges back to N_w,max by at most this many merges a step
#: (`compact_wake`), among vortices at most COMPACT_REACH slots apart in age (a sub-step sheds
#: an LEV and a TEV, so the same edge's previous vortex is one or two slots older).
COMPACT_PER_STEP = 16
COMPACT_REACH = 3
#: At most this many sub-steps of the whole step during a ring's encounter with the wing.
MAX_ENCOUNTER = 32
#: Columns of the per-pair state `pairs` (B, D, 6); the age runs on after a pair is removed.
PAIR_DRIFT_X, PAIR_DRIFT_Z, PAIR_GAMMA, PAIR_AGE, PAIR_FADE, PAIR_IMPOSED = range(6)
N_PAIR = 6
#: Channels of the per-step output array.
OUT_FX, OUT_FZ, OUT_MOMENT, OUT_ALPHA, OUT_SHED = range(5)
OUT_BOUND_GAMMA, OUT_TOTAL_GAMMA, OUT_IMPULSE_X, OUT_IMPULSE_Z = range(5, 9)
N_OUT = 9


def free_velocity_for(pair_kernel: PairKernel = "exact"):
    """`free_velocity` with a resolved pair kind (`pair_kernel.resolve`): "fast", the pairs'
    Γ/√(r_c⁴ + r⁴) by the f32 bitcode helper, or "exact" (the same code as ever: f64 stays
    bit for bit what the NumPy cross-check measured)."""
    fast = pair_kernel == "fast"
    pair = pair_func(pair_kernel)

    @ti.func
    def free_velocity(b, x, z, vort: ti.template(), n):
        """Velocity at (x, z) of free vortices [0, n), regularized: Γ ẑ×d / (2π √(r_c⁴ + r⁴)).

        vort: (B, 4, P) rows x, z, Γ, r_c⁴."""
        ux = 0.0
        uz = 0.0
        for j in range(n):
            dx = x - vort[b, 0, j]
            dz = z - vort[b, 1, j]
            r2 = dx * dx + dz * dz
            f = 0.0
            if ti.static(fast):
                f = pair(vort[b, 2, j], vort[b, 3, j] + r2 * r2)
            else:
                f = vort[b, 2, j] / ti.sqrt(vort[b, 3, j] + r2 * r2)
            ux -= f * dz
            uz += f * dx
        return ti.Vector([ux, uz]) * INV_2PI

    return free_velocity


@ti.func
def vortex_velocity(b, x, z, vort: ti.template(), j):
    """Velocity at (x, z) of free vortex j alone (the `free_velocity` pair)."""
    dx = x - vort[b, 0, j]
    dz = z - vort[b, 1, j]
    r2 = dx * dx + dz * dz
    f = vort[b, 2, j] / ti.sqrt(vort[b, 3, j] + r2 * r2)
    return ti.Vector([-f * dz, f * dx]) * INV_2PI


@ti.func
def bound_velocity(b, x, z, bound: ti.template(), guard, smoothed: ti.template()):
    """Velocity at a free vortex (x, z) of the bound vortices. On the wake's 3 mm blobs the
    singular kernel Γ ẑ×d / (2π r²) with r² floored at guard = r_c² (one divide, no root);
    `smoothed`, on a disturbance vortex of core r_c (guard = r_c⁴), regularized by that core,
    Γ ẑ×d / (2π √(r_c⁴ + r⁴)): a ring's 3 cm blob sees the plate's field smoothed over its
    core instead of being flung by the singular kernel.

    bound: (B, 3, N_b') rows x, z, Γ, zero-padded past N_b."""
    ux = 0.0
    uz = 0.0
    for j in range(bound.shape[2]):
        dx = x - bound[b, 0, j]
        dz = z - bound[b, 1, j]
        r2 = dx * dx + dz * dz
        f = 0.0
        if ti.static(smoothed):
            f = bound[b, 2, j] / ti.sqrt(guard + r2 * r2)
        else:
            f = bound[b, 2, j] / ti.max(r2, guard)
        ux -= f * dz
        uz += f * dx
    return ti.Vector([ux, uz]) * INV_2PI


@ti.func
def unit_normal_wash(r, src, n, core4):
    """n · velocity at r of a unit regularized vortex at src (an influence-matrix entry)."""
    d = r - src
    r2 = d.dot(d)
    return (n[1] * d[0] - n[0] * d[1]) * INV_2PI / ti.sqrt(core4 + r2 * r2)


@ti.func
def solve_surface(
    b,
    mode,
    kinv: ti.template(),
    base_wash: ti.template(),
    s_sys: ti.template(),
    r_le,
    e_t,
    n,
    pos_lev,
    pos_tev,
    p,
    convective: ti.template(),
):
    """Γ of the surface unknowns (s_sys row 1) for the right-hand side in row 0, in shedding
    `mode`. With the convective rule the constant inverse 𝒦₀⁻¹ (shed vortices at the fixed
    offsets) is corrected for the moved LEV/TEV columns by the Woodbury identity:
    Γ = 𝒦₀⁻¹(b − ΔC S⁻¹ y), y = (𝒦₀⁻¹b)[LEV, TEV], S = I + (𝒦₀⁻¹ΔC)[LEV, TEV] (2×2). Where
    the moved columns make 𝒦 near-singular (|det S| = |det 𝒦 / det 𝒦₀| < min_det_ratio: e.g.
    far shed vortices that barely touch the plate, between which Kelvin's Γ is ill-defined),
    the step keeps the fixed offsets: returns 0, else 1.

    Scratch rows of s_sys: 0 b, 1 Γ, 2–3 ΔC, 4 b'."""
    nb = p.n_bound
    moved = 0
    if ti.static(convective):
        # ΔC (rows 2, 3): the moved columns minus those 𝒦₀ was built with. Row 0 prescribes
        # Γ_b1 in SUCTION mode, and there is no LEV column in ATTACHED mode.
        for i in range(nb + 1):
            r = r_le + (i * p.panel_length) * e_t
            dc_lev = 0.0
            dc_tev = 0.0
            if i > 0 or mode != SUCTION:
                if mode != ATTACHED:
                    dc_lev = unit_normal_wash(r, pos_lev, n, p.shed_core4) - base_wash[0, i]
                dc_tev = unit_normal_wash(r, pos_tev, n, p.shed_core4) - base_wash[1, i]
            s_sys[b, 2, i] = dc_lev
            s_sys[b, 3, i] = dc_tev
        s_sys[b, 2, nb + 1] = 0.0
        s_sys[b, 3, nb + 1] = 0.0
    if ti.static(convective):
        # Only the LEV and TEV rows of 𝒦₀⁻¹ enter S and y; the correction is then folded into
        # the right-hand side, b' = b − ΔC S⁻¹ y, and a single mat-vec gives Γ = 𝒦₀⁻¹ b'.
        y0 = 0.0
        y1 = 0.0
        s00 = 1.0
        s01 = 0.0
        s10 = 0.0
        s11 = 1.0
        for j in range(nb + 1):
            k_lev = kinv[mode, nb, j]
            k_tev = kinv[mode, nb + 1, j]
            y0 += k_lev * s_sys[b, 0, j]
            y1 += k_tev * s_sys[b, 0, j]
            s00 += k_lev * s_sys[b, 2, j]
            s01 += k_lev * s_sys[b, 3, j]
            s10 += k_tev * s_sys[b, 2, j]
            s11 += k_tev * s_sys[b, 3, j]
        y0 += kinv[mode, nb, nb + 1] * s_sys[b, 0, nb + 1]
        y1 += kinv[mode, nb + 1, nb + 1] * s_sys[b, 0, nb + 1]
        det = s00 * s11 - s01 * s10  # = det 𝒦 / det 𝒦₀ (the matrix determinant lemma)
        w0 = 0.0
        w1 = 0.0
        if ti.abs(det) >= p.min_det_ratio:
            moved = 1
            w0 = (s11 * y0 - s01 * y1) / det
            w1 = (s00 * y1 - s10 * y0) / det
        for i in range(nb + 2):
            s_sys[b, 4, i] = s_sys[b, 0, i] - s_sys[b, 2, i] * w0 - s_sys[b, 3, i] * w1
    src = 4 if ti.static(convective) else 0
    # The rows run over the zero-padded LANES-multiple width: a 22-long reduction would run
    # only in the scalar remainder of the vectorized loop, one add-latency per term.
    for i in range(nb + 2):
        acc = 0.0
        for j in range(kinv.shape[2]):
            acc += kinv[mode, i, j] * s_sys[b, src, j]
        s_sys[b, 1, i] = acc
    return moved


@ti.func
def encounter_substeps(b, g, vort: ti.template(), dact: ti.template(), pairs: ti.template(), p):
    """Sub-steps for the coming step: 1, or, while a live disturbance vortex is within
    `encounter_reach` (plus its core and one step's relative travel) of the chord, enough
    that the wing and the ring close by at most `encounter_step` per sub-step; and after a
    pair was cut, until it has faded and the wing has flown `encounter_wake` further, enough
    that the wing moves at most `encounter_step` past the wake the encounter shed (that wake,
    LEVs over the suction side, passes the plate after the ring is gone). ≤ MAX_ENCOUNTER.

    The window is measured from the nearest point of the chord, in metres: measured from
    mid-chord with half a chord of reach, as it first was, a ring vortex passing 6 cm off an
    edge was sub-stepped only through the travel slack, i.e. at 10 ms and not at 2.5 ms."""
    r_ref, v_ref, _ = _wing_kinematics(g, p.wing_arm)
    e_t = -ti.Vector([ti.cos(g[THETA]), ti.sin(g[THETA])])
    r_mid = r_ref + (0.5 * p.chord - p.ref_s) * e_t
    v_w = v_ref.norm()
    n_sub = 1
    for q in range(dact.shape[1]):
        age = pairs[b, q, PAIR_AGE]
        after = ti.max(pairs[b, q, PAIR_FADE], 0.0) + p.encounter_wake / ti.max(v_w, 1e-6)
        if age >= 0.0 and age < after:
            n = ti.cast(ti.ceil(v_w * p.dt / p.encounter_step), ti.i32)
            n_sub = ti.max(n_sub, ti.min(n, MAX_ENCOUNTER))
        if dact[b, q] != 0:
            a = ti.Vector([vort[b, 0, 2 * q], vort[b, 1, 2 * q]])
            c = ti.Vector([vort[b, 0, 2 * q + 1], vort[b, 1, 2 * q + 1]])
            sep = ti.max((a - c).norm(), 1e-6)
            drift = ti.Vector([pairs[b, q, PAIR_DRIFT_X], pairs[b, q, PAIR_DRIFT_Z]])
            # Closing speed of wing and ring: their relative velocity (the pair's drift; its
            # self-induced speed on top where it is not imposed) and the edges' rotation.
            speed = (drift - v_ref).norm() + 0.5 * p.chord * ti.abs(g[THETADOT])
            if pairs[b, q, PAIR_IMPOSED] == 0.0:
                speed += ti.abs(vort[b, 2, 2 * q]) / (2.0 * math.pi * sep)
            travel = speed * p.dt
            for k in ti.static(range(2)):
                r = a if k == 0 else c
                along = clamp((r - r_mid).dot(e_t), -0.5 * p.chord, 0.5 * p.chord)
                reach = p.encounter_reach + travel + ti.sqrt(ti.sqrt(vort[b, 3, 2 * q + k]))
                if (r - r_mid - along * e_t).norm() < reach:
                    n = ti.cast(ti.ceil(travel / p.encounter_step), ti.i32)
                    n_sub = ti.max(n_sub, ti.min(n, MAX_ENCOUNTER))
    return n_sub


@ti.func
def disturbance_velocity(b, x, z, vort: ti.template(), vel: ti.template(), n, tau):
    """Velocity at (x, z) of the disturbance vortices [0, n) moved by tau·velocity, and the
    squared distance (core² added) to the nearest live one."""
    ux = 0.0
    uz = 0.0
    near2 = 1e30
    for j in range(n):
        g = vort[b, 2, j]
        if g != 0.0:
            dx = x - (vort[b, 0, j] + tau * vel[b, 0, j])
            dz = z - (vort[b, 1, j] + tau * vel[b, 1, j])
            r2 = dx * dx + dz * dz
            f = g / ti.sqrt(vort[b, 3, j] + r2 * r2)
            ux -= f * dz
            uz += f * dx
            near2 = ti.min(near2, r2 + ti.sqrt(vort[b, 3, j]))
    return ti.Vector([ux, uz]) * INV_2PI, near2


@ti.func
def lane_padded(n, cap):
    """n rounded up to a multiple of LANES, at most cap."""
    return ti.min((n + LANES - 1) // LANES * LANES, cap)


@ti.func
def gather_split(n, cap):
    """(n_vec, n_end): gather [0, n_vec) in the vectorized loop (a LANES multiple, padded with
    Γ = 0 slots) and [n_vec, n_end) one by one. A few vortices over a LANES multiple (the wake
    at N_w,max plus this step's shed vortices) are cheaper alone than padded to the next one."""
    n_vec = lane_padded(n, cap)
    n_end = n_vec
    extra = n % LANES
    if extra != 0 and extra <= TAIL_ALONE:
        n_vec = n - extra
        n_end = n
    return n_vec, n_end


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


@ti.func
def decay_wake(b, vort: ti.template(), wake0, n_free, decay):
    """Stage decay: the wake's Γ times e^(-γΔt); returns ΣΓ of the free vortices."""
    free_total = 0.0
    for j in range(n_free):
        if j >= wake0:
            vort[b, 2, j] = vort[b, 2, j] * decay
        free_total += vort[b, 2, j]
    return free_total


@ti.func
def place_bound(b, s_bound: ti.template(), r_le, e_t, p):
    """The bound vortices at the panels' centres (s_bound rows 0-1)."""
    nb = p.n_bound
    for i in range(nb):
        rb = r_le + ((i + 0.5) * p.panel_length) * e_t
        s_bound[b, 0, i] = rb[0]
        s_bound[b, 1, i] = rb[1]


@ti.func
def shed_positions(r_le, e_t, n, v_le, v_te, h, p):
    """Stage shed (the convective rule): the LEV and TEV at `shed_fraction` of the flow's
    travel past the edge in the step (module docstring)."""
    frac_dt = p.shed_fraction * h
    tev_s = p.chord + clamp(frac_dt * v_te.norm(), p.shed_floor, p.shed_cap)
    # The LEV leaves along the flow past the LE (the shear layer over
    # the suction side), turned off the chord to at least the angle
    # asin(lev_clearance): a vortex lying over the plate near it would
    # mimic the bound vortices below and make the system singular.
    lev_d = clamp(frac_dt * v_le.norm(), p.shed_floor, p.shed_cap)
    dirv = v_le / ti.max(v_le.norm(), 1e-12)
    h_n = dirv.dot(n)
    if ti.abs(h_n) < p.lev_clearance:
        side = 1.0 if h_n >= 0 else -1.0
        tang = dirv - h_n * n
        tang = tang / ti.max(tang.norm(), 1e-12)
        cos_min = ti.sqrt(1.0 - p.lev_clearance**2)
        dirv = cos_min * tang + side * p.lev_clearance * n
    off = lev_d * dirv
    pos_lev = r_le + off
    pos_tev = r_le + tev_s * e_t
    return pos_lev, pos_tev


@ti.func
def solve(
    b,
    alpha,
    v_ref,
    kinv: ti.template(),
    base_wash: ti.template(),
    s_sys: ti.template(),
    r_le,
    e_t,
    n,
    pos_lev,
    pos_tev,
    p,
    convective: ti.template(),
    suction_lev: ti.template(),
):
    """Stage solve: the shedding mode and Γ of the surface unknowns (s_sys row 1). Returns
    (shed, moved): whether an LEV is shed, and whether the moved shed positions were kept."""
    shed = 0
    mode = ATTACHED
    if ti.static(not suction_lev):
        if ti.abs(alpha) > p.alpha_crit:
            shed = 1
            mode = SEPARATED
    moved = 0
    # One call site (a second inlined copy slows the whole step): the
    # attached solve, then, with the LE suction over its critical value,
    # the solve that sheds the LEV holding it there.
    for attempt in range(2):
        moved = solve_surface(
            b,
            mode,
            kinv,
            base_wash,
            s_sys,
            r_le,
            e_t,
            n,
            pos_lev,
            pos_tev,
            p,
            convective,
        )
        again = 0
        if ti.static(suction_lev):
            g1 = s_sys[b, 1, 0]
            g_crit = p.lesp_crit * v_ref.norm() * p.panel_length
            if attempt == 0 and ti.abs(g1) > g_crit:
                again = 1
                shed = 1
                mode = SUCTION
                s_sys[b, 0, 0] = g_crit if g1 > 0 else -g_crit
        if again == 0:
            break
    return shed, moved


@ti.func
def bernoulli_loads(
    b,
    vort: ti.template(),
    s_bound: ti.template(),
    s_sys: ti.template(),
    gb: ti.template(),
    n_before,
    n_free,
    r_ref,
    v_ref,
    w,
    e_t,
    n,
    g_lev,
    h,
    p,
):
    """Stage loads, unsteady Bernoulli on each panel,
    Δp_i = ρ[Γ_i/l_b ṽ·e_t + ∂/∂t Σ_{j≤i}Γ_j + Γ_LEV/Δt]; updates Γ_B (gb, s_bound row 2).
    Returns the wing force, its moment (nose-up positive), ΣΓ_B and the bound impulse."""
    nb = p.n_bound
    f_w = ti.Vector([0.0, 0.0])
    m_w = 0.0
    cum = 0.0
    imp = ti.Vector([0.0, 0.0])
    bound_total = 0.0
    for i in range(nb):
        rb = ti.Vector([s_bound[b, 0, i], s_bound[b, 1, i]])
        v = ti.Vector([s_bound[b, 3, i], s_bound[b, 4, i]])
        for j in range(n_before, n_free):
            v += vortex_velocity(b, rb[0], rb[1], vort, j)
        v -= v_ref + w * ti.Vector([-(rb - r_ref)[1], (rb - r_ref)[0]])
        g_new = s_sys[b, 1, i]
        cum += g_new - gb[b, i]
        dp = p.air_density * (g_new / p.panel_length * v.dot(e_t) + (cum + g_lev) / h)
        f = p.panel_length * p.span * dp
        f_w += f * n
        m_w -= f * ((i + 0.5) * p.panel_length - p.ref_s)  # nose-up positive
        gb[b, i] = g_new
        s_bound[b, 2, i] = g_new
        bound_total += g_new
        imp += g_new * ti.Vector([rb[1], -rb[0]])
    return f_w, m_w, bound_total, imp


@ti.func
def cut_pairs(
    b,
    vort: ti.template(),
    s_vel: ti.template(),
    dact: ti.template(),
    pairs: ti.template(),
    r_le,
    e_t,
    n,
    h,
    p,
):
    """Stage cut: a pair crossing the offset chord is cut and fades out; returns the live
    pairs."""
    n_pairs = dact.shape[1]
    # A pair is cut when it, or its midpoint's path, crosses the offset
    # chord;
    # a cut pair fades out linearly over its fade time (0: removed at once).
    q1 = r_le - p.cut_offset * n
    q2 = q1 + p.chord * e_t
    live_pairs = 0
    for q in range(n_pairs):
        if dact[b, q] != 0:
            i0 = 2 * q
            i1 = 2 * q + 1
            a_old = ti.Vector([vort[b, 0, i0], vort[b, 1, i0]])
            b_old = ti.Vector([vort[b, 0, i1], vort[b, 1, i1]])
            a_new = a_old + h * ti.Vector([s_vel[b, 0, i0], s_vel[b, 1, i0]])
            b_new = b_old + h * ti.Vector([s_vel[b, 0, i1], s_vel[b, 1, i1]])
            mid_old = 0.5 * (a_old + b_old)
            mid_new = 0.5 * (a_new + b_new)
            age = pairs[b, q, PAIR_AGE]
            if age >= 0.0:
                age += h
            elif pairs[b, q, PAIR_FADE] >= 0.0 and (
                segments_cross(a_new, b_new, q1, q2) or segments_cross(mid_old, mid_new, q1, q2)
            ):
                # Aged from when the midpoint crossed the chord line within
                # the step, so the fade does not start on the step grid.
                h_old = (mid_old - q1).dot(n)
                h_new = (mid_new - q1).dot(n)
                lam = 1.0
                if h_old != h_new:
                    lam = clamp(h_old / (h_old - h_new), 0.0, 1.0)
                age = (1.0 - lam) * h
            pairs[b, q, PAIR_AGE] = age
            if age >= 0.0:
                fade = pairs[b, q, PAIR_FADE]
                left = 0.0
                if fade > 0.0:
                    left = ti.max(0.0, 1.0 - age / fade)
                g_left = left * pairs[b, q, PAIR_GAMMA]
                vort[b, 2, i0] = g_left
                vort[b, 2, i1] = -g_left
                if left <= 0.0:
                    dact[b, q] = 0
            if dact[b, q] != 0:
                live_pairs += 1
        elif pairs[b, q, PAIR_AGE] >= 0.0:
            # Removed: aged on, for the sub-steps after the encounter.
            pairs[b, q, PAIR_AGE] += h
    return live_pairs


@ti.func
def convect(b, vort: ti.template(), s_vel: ti.template(), wake0, n_free, live_pairs, h):
    """Stage convect: Euler; a wake vortex near a disturbance vortex in sub-steps."""
    # Wake first (it reads the disturbance vortices' start positions).
    for i in range(wake0, n_free):
        x = vort[b, 0, i]
        z = vort[b, 1, i]
        vx = s_vel[b, 0, i]
        vz = s_vel[b, 1, i]
        n_wsub = 1
        v_dist = ti.Vector([0.0, 0.0])
        if live_pairs > 0:
            v_dist, near2 = disturbance_velocity(b, x, z, vort, s_vel, wake0, 0.0)
            step2 = v_dist.norm_sqr() * h * h
            ratio = ti.sqrt(step2 / near2) / SUBSTEP_FRACTION
            n_wsub = ti.min(ti.cast(ti.ceil(ratio), ti.i32), MAX_SUBSTEPS)
        if n_wsub > 1:
            v_rest = ti.Vector([vx, vz]) - v_dist
            hs = h / n_wsub
            pos = ti.Vector([x, z])
            for ks in range(n_wsub):
                v1, _ = disturbance_velocity(b, pos[0], pos[1], vort, s_vel, wake0, ks * hs)
                mid = pos + 0.5 * hs * (v_rest + v1)
                v2, _ = disturbance_velocity(b, mid[0], mid[1], vort, s_vel, wake0, (ks + 0.5) * hs)
                pos += hs * (v_rest + v2)
            vort[b, 0, i] = pos[0]
            vort[b, 1, i] = pos[1]
        else:
            vort[b, 0, i] = x + vx * h
            vort[b, 1, i] = z + vz * h
    for i in range(ti.min(wake0, n_free)):
        vort[b, 0, i] = vort[b, 0, i] + s_vel[b, 0, i] * h
        vort[b, 1, i] = vort[b, 1, i] + s_vel[b, 1, i] * h


@ti.func
def merge_weight(g0, g1, weighted: ti.template()):
    """The first vortex's share of the merged position: |Γ|-weighted, or the paper's mean."""
    a0 = 0.5
    if ti.static(weighted):
        wsum = ti.abs(g0) + ti.abs(g1)
        if wsum > 0:
            a0 = ti.abs(g0) / wsum
    return a0


@ti.func
def merge_oldest(b, vort: ti.template(), wake0, nw, wake_limit, weighted: ti.template()):
    """Stage merge: the two oldest wake vortices while over the limit (the oldest slot
    accumulates); returns N_w."""
    while nw > wake_limit:
        merge_pair(b, vort, wake0, wake0 + 1, wake0 + nw - 1, weighted)
        nw -= 1
    return nw


@ti.func
def merge_pair(b, vort: ti.template(), j, k, last, weighted: ti.template()):
    """Merge slot k into slot j < k (Γ_j + Γ_k at their `merge_weight` centroid) and shift
    slots k+1..last down one; the vacated last slot gets Γ = 0."""
    gj = vort[b, 2, j]
    gk = vort[b, 2, k]
    a0 = merge_weight(gj, gk, weighted)
    vort[b, 0, j] = a0 * vort[b, 0, j] + (1.0 - a0) * vort[b, 0, k]
    vort[b, 1, j] = a0 * vort[b, 1, j] + (1.0 - a0) * vort[b, 1, k]
    vort[b, 2, j] = gj + gk
    for i in range(k, last):
        vort[b, 0, i] = vort[b, 0, i + 1]
        vort[b, 1, i] = vort[b, 1, i + 1]
        vort[b, 2, i] = vort[b, 2, i + 1]
    vort[b, 2, last] = 0.0


@ti.func
def compact_wake(b, vort: ti.template(), wake0, nw, wake_limit, r_ref, weighted: ti.template()):
    """Stage merge, after an encounter: while over the limit, merge the pair that changes the
    flow at the wing least. Candidates are same-sign vortices at most `COMPACT_REACH` slots
    apart in age; the cost is Spalart's (1988), |Γ_jΓ_k| / |Γ_j + Γ_k| · d_jk² / r³, the
    quadrupole the merge leaves at distance r (the merged centroid to x_w). Returns N_w."""
    while nw > wake_limit:
        best = 0.0
        bj = -1
        bk = -1
        last = wake0 + nw - 1
        for j in range(wake0, last):
            gj = vort[b, 2, j]
            for dk in ti.static(range(1, COMPACT_REACH + 1)):
                k = j + dk
                if k <= last and gj * vort[b, 2, k] >= 0.0:
                    gk = vort[b, 2, k]
                    a0 = merge_weight(gj, gk, weighted)
                    dx = vort[b, 0, j] - vort[b, 0, k]
                    dz = vort[b, 1, j] - vort[b, 1, k]
                    cx = vort[b, 0, k] + a0 * dx - r_ref[0]
                    cz = vort[b, 1, k] + a0 * dz - r_ref[1]
                    r2 = cx * cx + cz * cz
                    den = ti.max(ti.abs(gj + gk) * r2 * ti.sqrt(r2), 1e-30)
                    cost = ti.abs(gj * gk) * (dx * dx + dz * dz) / den
                    if bj < 0 or cost < best:
                        best = cost
                        bj = j
                        bk = k
        if bj < 0:
            break
        merge_pair(b, vort, bj, bk, last, weighted)
        nw -= 1
    return nw


def rollout_kernel_for(fp, pair_kernel: PairKernel = "exact") -> tuple:
    """The (Params struct, kernel) for Taichi float type `fp` (ti.f32 or ti.f64), its
    free-vortex pairs evaluated by `pair_kernel` where it applies (`pair_kernel.resolve`:
    "fast" is the f32 bitcode helper on the x64 CPU, exact elsewhere).

    Struct field types bind when the struct is made, so it is built per precision, after
    `ti.init`, rather than at import.
    """
    return _build(fp, resolve_pair(pair_kernel, fp))


@functools.cache
def _build(fp, pair_kernel):
    # The kernel body's `free_velocity` is this build's, with the resolved pair.
    free_velocity = free_velocity_for(pair_kernel)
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
        bound_floor2=fp,  # floor of r² in the singular kernel
        shed_core4=fp,  # r_c⁴ of the wake (and of the shed vortices)
        shed_fraction=fp,  # convective shedding: fraction of the flow's travel past the edge
        shed_floor=fp,  # convective shedding: least distance from the edge [m]
        shed_cap=fp,
        lev_clearance=fp,  # convective shedding: sine of the LEV's least angle off the chord
        min_det_ratio=fp,  # convective shedding: least |det 𝒦 / det 𝒦₀| before falling back
        decay_factor=fp,  # e^{-γ Δt}
        decay_rate=fp,  # γ, for sub-steps
        encounter_step=fp,  # closing distance of wing and ring per encounter sub-step [m]
        encounter_reach=fp,  # a ring vortex this near the chord starts the sub-steps [m]
        encounter_wake=fp,  # ... which go on until the wing has flown this far past a cut [m]
        alpha_crit=fp,
        lesp_crit=fp,  # LESP_crit: Γ_b1,crit / (|v_w| l_b)
        cut_offset=fp,  # chord line offset against n for the disturbance cut (0.02 c)
        n_bound=ti.i32,
        max_wake=ti.i32,
        encounter_reserve=ti.i32,  # wake slots over N_w,max while in encounter sub-steps
    )

    @ti.func
    def plate_velocities(
        b,
        vort: ti.template(),
        s_bound: ti.template(),
        s_sys: ti.template(),
        r_le,
        e_t,
        n,
        r_ref,
        v_ref,
        w,
        n_gather,
        p,
    ):
        """Stage plate: one wake gather over the plate's 2 N_b + 1 points, alternately
        collocation points (no-through-flow, s_sys row 0) and bound vortices (s_bound rows
        3-4, for the loads); returns ṽ = v_free - v_plate at the LE and the TE."""
        nb = p.n_bound
        v_le = ti.Vector([0.0, 0.0])
        v_te = ti.Vector([0.0, 0.0])
        for kp in range(2 * nb + 1):
            r = r_le + (kp * 0.5 * p.panel_length) * e_t
            v = free_velocity(b, r[0], r[1], vort, n_gather)
            i = kp // 2
            if kp % 2 == 1:
                s_bound[b, 3, i] = v[0]
                s_bound[b, 4, i] = v[1]
            else:
                v -= v_ref + w * ti.Vector([-(r - r_ref)[1], (r - r_ref)[0]])
                s_sys[b, 0, i] = -v.dot(n)
                if i == 0:
                    v_le = v
                if i == nb:
                    v_te = v
        return v_le, v_te

    @ti.func
    def vortex_velocities(
        b,
        vort: ti.template(),
        s_bound: ti.template(),
        s_vel: ti.template(),
        pairs: ti.template(),
        wake0,
        n_free,
        n_gather,
        n_tail,
        p,
    ):
        """Stage velocities: every free vortex's, from the free and bound vortices at t, plus
        a disturbance pair's imposed drift (s_vel)."""
        for i in range(n_free):
            x = vort[b, 0, i]
            z = vort[b, 1, i]
            v = free_velocity(b, x, z, vort, n_gather)
            for j in range(n_gather, n_tail):
                v += vortex_velocity(b, x, z, vort, j)
            if i >= wake0:
                v += bound_velocity(b, x, z, s_bound, p.bound_floor2, False)
            else:
                v += bound_velocity(b, x, z, s_bound, vort[b, 3, i], True)
                q = i // 2
                drift = ti.Vector([pairs[b, q, PAIR_DRIFT_X], pairs[b, q, PAIR_DRIFT_Z]])
                if pairs[b, q, PAIR_IMPOSED] != 0.0:
                    v = drift
                else:
                    v += drift
            s_vel[b, 0, i] = v[0]
            s_vel[b, 1, i] = v[1]

    @ti.kernel
    def rollout_kernel(
        p: Params,
        kinv: ti.types.ndarray(),  # (3, M, M') 𝒦⁻¹ [attached, separated, suction], 0-padded
        base_wash: ti.types.ndarray(),  # (2, N_c) n·u of unit LEV/TEV at the fixed offsets
        xg: ti.types.ndarray(),  # (B, 7) glider state, in/out
        gb: ti.types.ndarray(),  # (B, N_b) Γ_B, in/out
        vort: ti.types.ndarray(),  # (B, 4, P) free vortices: x, z [m], Γ [m²/s], r_c⁴ [m⁴]
        wcount: ti.types.ndarray(),  # (B,) live wake vortices N_w, in/out
        dact: ti.types.ndarray(),  # (B, D) disturbance pair alive flags, in/out
        pairs: ti.types.ndarray(),  # (B, D, 6) drift, Γ₀, cut age, fade time, imposed; in/out
        u: ti.types.ndarray(),  # (B, T) elevator rate commands [rad/s] (added to the policy's)
        policy: ti.types.ndarray(),  # (T, 15) [x̄_k (7), H_k (7), ū_k] (feedback mode only)
        kin: ti.types.ndarray(),  # (B, T, 7) prescribed glider states (prescribed mode only)
        traj: ti.types.ndarray(),  # (B, T+1, 7) out
        out: ti.types.ndarray(),  # (B, T, 9) per-step outputs, channels OUT_*, out
        snap: ti.types.ndarray(),  # (B, T, 3, P) free vortices after each step (record only)
        snap_flags: ti.types.ndarray(),  # (B, T, 1 + D) wake count, pair flags (record only)
        s_sys: ti.types.ndarray(),  # (B, 5, M') scratch (zero past M), rows: see `solve_surface`
        s_bound: ti.types.ndarray(),  # (B, 5, N_b') scratch: bound vortices x, z, Γ, free u, w
        s_vel: ti.types.ndarray(),  # (B, 2, P) scratch: free vortex velocities
        prescribed: ti.template(),
        vpm_wing: ti.template(),
        weighted_merge: ti.template(),
        convective_shed: ti.template(),
        suction_lev: ti.template(),
        record: ti.template(),
        feedback: ti.template(),
        task_pad: ti.template(),
    ):
        n_inst = xg.shape[0]
        n_steps = u.shape[1]
        n_pairs = dact.shape[1]
        wake0 = 2 * n_pairs  # first wake slot
        n_slots = vort.shape[2]
        nb = p.n_bound
        for k in range(n_inst * task_pad):
            if k % task_pad == 0:
                b = k // task_pad
                g = ti.Vector.zero(fp, NX)
                for i in ti.static(range(NX)):
                    g[i] = xg[b, i]
                nw = wcount[b]
                for t in range(n_steps):
                    if ti.static(prescribed):
                        for i in ti.static(range(NX)):
                            g[i] = kin[b, t, i]
                    for i in ti.static(range(NX)):
                        traj[b, t, i] = g[i]
                    cmd = 0.0
                    if ti.static(not prescribed):
                        cmd = u[b, t]
                        if ti.static(feedback):  # TVLQR: u_k = ū_k - H_k (x_k - x̄_k)
                            cmd += policy[t, 2 * NX]
                            for j in ti.static(range(NX)):
                                cmd -= policy[t, NX + j] * (g[j] - policy[t, j])
                    # A disturbance vortex about to meet the wing: the whole step in sub-steps
                    # (same command), so the encounter is resolved whatever Δt.
                    n_sub = 1
                    if ti.static(vpm_wing):
                        n_sub = encounter_substeps(b, g, vort, dact, pairs, p)
                    h = p.dt / n_sub
                    # Sub-steps shed n_sub times as many vortices: merging them into the oldest
                    # at N_w,max would spend the wake's time span on the encounter itself.
                    wake_limit = p.max_wake
                    compact = 0
                    if n_sub > 1:
                        wake_limit += p.encounter_reserve
                    elif nw > wake_limit:  # after an encounter: see `compact_wake`
                        wake_limit = nw
                        compact = 1
                    decay = p.decay_factor
                    if n_sub > 1:
                        decay = ti.exp(-p.decay_rate * h)
                    g_start = g
                    f_sum = ti.Vector([0.0, 0.0])
                    m_sum = 0.0
                    alpha_start = 0.0
                    shed_any = 0
                    for sub in range(n_sub):
                        if ti.static(prescribed):
                            # Between the prescribed samples: carried by their velocities.
                            g[X] = g_start[X] + sub * h * g_start[XDOT]
                            g[Z] = g_start[Z] + sub * h * g_start[ZDOT]
                            g[THETA] = g_start[THETA] + sub * h * g_start[THETADOT]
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
                            n_free = wake0 + nw
                            free_total = decay_wake(b, vort, wake0, n_free, decay)
                            place_bound(b, s_bound, r_le, e_t, p)
                            n_gather = lane_padded(n_free, n_slots)
                            v_le, v_te = plate_velocities(
                                b, vort, s_bound, s_sys, r_le, e_t, n, r_ref, v_ref, w, n_gather, p
                            )
                            s_sys[b, 0, nb + 1] = -free_total
                            base_lev = r_le + p.lev_s * e_t
                            base_tev = r_le + p.tev_s * e_t
                            pos_lev = base_lev
                            pos_tev = base_tev
                            if ti.static(convective_shed):
                                pos_lev, pos_tev = shed_positions(r_le, e_t, n, v_le, v_te, h, p)
                            shed, moved = solve(
                                b,
                                alpha,
                                v_ref,
                                kinv,
                                base_wash,
                                s_sys,
                                r_le,
                                e_t,
                                n,
                                pos_lev,
                                pos_tev,
                                p,
                                convective_shed,
                                suction_lev,
                            )
                            if moved == 0:
                                pos_lev = base_lev
                                pos_tev = base_tev
                            g_lev = s_sys[b, 1, nb]
                            n_before = n_free
                            # Shed vortices join the wake now: they are part of the flow at time t.
                            if shed != 0:
                                vort[b, 0, n_free] = pos_lev[0]
                                vort[b, 1, n_free] = pos_lev[1]
                                vort[b, 2, n_free] = g_lev
                                n_free += 1
                            vort[b, 0, n_free] = pos_tev[0]
                            vort[b, 1, n_free] = pos_tev[1]
                            vort[b, 2, n_free] = s_sys[b, 1, nb + 1]
                            n_free += 1
                            nw = n_free - wake0
                            f_w, m_w, bound_total, imp = bernoulli_loads(
                                b,
                                vort,
                                s_bound,
                                s_sys,
                                gb,
                                n_before,
                                n_free,
                                r_ref,
                                v_ref,
                                w,
                                e_t,
                                n,
                                g_lev,
                                h,
                                p,
                            )
                            total = bound_total
                            for j in range(n_free):
                                total += vort[b, 2, j]
                                imp += vort[b, 2, j] * ti.Vector([vort[b, 1, j], -vort[b, 0, j]])
                            out[b, t, OUT_BOUND_GAMMA] = bound_total
                            out[b, t, OUT_TOTAL_GAMMA] = total
                            out[b, t, OUT_IMPULSE_X] = imp[0]
                            out[b, t, OUT_IMPULSE_Z] = imp[1]
                            n_gather, n_tail = gather_split(n_free, n_slots)
                            vortex_velocities(
                                b, vort, s_bound, s_vel, pairs, wake0, n_free, n_gather, n_tail, p
                            )
                            live_pairs = cut_pairs(b, vort, s_vel, dact, pairs, r_le, e_t, n, h, p)
                            convect(b, vort, s_vel, wake0, n_free, live_pairs, h)
                            nw = merge_oldest(b, vort, wake0, nw, wake_limit, weighted_merge)
                            if compact != 0:
                                target = ti.max(p.max_wake, nw - COMPACT_PER_STEP)
                                nw = compact_wake(b, vort, wake0, nw, target, r_ref, weighted_merge)
                        else:
                            f_w = flat_plate_force(g[THETA], v_ref, p.wing_area, p.air_density)
                        f_sum += f_w
                        m_sum += m_w
                        shed_any = ti.max(shed_any, shed)
                        if sub == 0:
                            alpha_start = alpha
                        if ti.static(not prescribed):
                            g = glider_step(g, cmd, f_w, m_w, p, h)
                    if ti.static(prescribed):
                        g = g_start
                    # Loads averaged over the step's sub-steps: their impulse is the step's.
                    out[b, t, OUT_FX] = f_sum[0] / n_sub
                    out[b, t, OUT_FZ] = f_sum[1] / n_sub
                    out[b, t, OUT_MOMENT] = m_sum / n_sub
                    out[b, t, OUT_ALPHA] = alpha_start
                    out[b, t, OUT_SHED] = shed_any
                    if ti.static(record):
                        snap_flags[b, t, 0] = nw
                        for q in range(n_pairs):
                            snap_flags[b, t, 1 + q] = dact[b, q]
                        for c in ti.static(range(3)):
                            for j in range(n_slots):
                                snap[b, t, c, j] = vort[b, c, j]
                for i in ti.static(range(NX)):
                    traj[b, n_steps, i] = g[i]
                    xg[b, i] = g[i]
                wcount[b] = nw

    return Params, rollout_kernel
