"""Planar glider rigid-body dynamics (paper §III-B) as per-element Taichi functions.

State x_g = [x, z, θ, φ, ẋ, ż, θ̇] (SI; x forward, z up, θ nose-up, φ elevator deflection
relative to the body), input u = φ̇. Defaults are the MIT perching glider "R1"
(Drake's GliderPlant.m). Moments come from the cross product of the true lever arm
(CG → surface) with each force, which for the elevator gives τ_e = -F_e (l cos φ + l_e).
"""

from __future__ import annotations

from dataclasses import dataclass

import taichi as ti

#: Index of each glider state in x_g.
X, Z, THETA, PHI, XDOT, ZDOT, THETADOT = range(7)
NX = 7


@dataclass(frozen=True)
class GliderParams:
    """Glider constants. The paper gives no chord or span: chord·span = S_w."""

    mass: float = 0.08  # m [kg]
    inertia: float = 0.0015  # I [kg m²]
    wing_area: float = 0.0885  # S_w [m²]
    elevator_area: float = 0.0147  # S_e [m²]
    wing_arm: float = 0.0  # l_w [m], CG to wing reference point, aft positive
    tail_arm: float = 0.27  # l [m], CG to elevator hinge
    elevator_arm: float = 0.022  # l_e [m], hinge to elevator centre
    chord: float = 0.15  # c [m]; span s = S_w / c
    air_density: float = 1.204  # ρ [kg/m³]
    gravity: float = 9.81  # g [m/s²]
    elevator_min: float = -0.9473  # φ_min [rad]
    elevator_max: float = 0.4463  # φ_max [rad]
    elevator_rate_max: float = 13.0  # |φ̇| limit [rad/s]

    @property
    def span(self) -> float:
        """s = S_w / c [m]."""
        return self.wing_area / self.chord


@ti.func
def cross2(a, b):
    """ẑ-component of a × b in the (x, z) plane (positive counter-clockwise, nose-up)."""
    return a[0] * b[1] - a[1] * b[0]


@ti.func
def plate_normal(angle):
    """Upward plate normal n = [-sin(angle), cos(angle)]."""
    return ti.Vector([-ti.sin(angle), ti.cos(angle)])


@ti.func
def flat_plate_force(angle, vel, area, rho):
    """Quasi-static flat plate: F = ρ S sin(α) |v|² n, α = angle - atan2(v_z, v_x)."""
    alpha = angle - ti.atan2(vel[1], vel[0])
    return rho * area * ti.sin(alpha) * vel.norm_sqr() * plate_normal(angle)


@ti.func
def wing_kinematics(xg, lw):
    """Wing reference point x_w, its velocity ẋ_w (paper §III-B) and the arm CG → x_w."""
    c = ti.cos(xg[THETA])
    s = ti.sin(xg[THETA])
    arm = ti.Vector([-lw * c, -lw * s])
    pos = ti.Vector([xg[X], xg[Z]]) + arm
    vel = ti.Vector([xg[XDOT] + lw * xg[THETADOT] * s, xg[ZDOT] - lw * xg[THETADOT] * c])
    return pos, vel, arm


@ti.func
def elevator_kinematics(xg, phidot, tail_arm, le):
    """Elevator centre x_e, velocity ẋ_e and the arm CG → x_e (paper §III-B)."""
    th = xg[THETA]
    te = th + xg[PHI]
    lt = tail_arm
    arm = ti.Vector([-lt * ti.cos(th) - le * ti.cos(te), -lt * ti.sin(th) - le * ti.sin(te)])
    w = xg[THETADOT]
    we = w + phidot
    vel = ti.Vector(
        [
            xg[XDOT] + lt * w * ti.sin(th) + le * we * ti.sin(te),
            xg[ZDOT] - lt * w * ti.cos(th) - le * we * ti.cos(te),
        ]
    )
    return vel, arm


@ti.func
def clamp(v, lo, hi):
    return ti.min(ti.max(v, lo), hi)


@ti.func
def glider_step(xg, u, wing_force, wing_moment, gp, dt):
    """One glider step given the wing loads at the current state: velocities by Euler, x and
    z by the step's mean velocity, θ by the new one (symplectic Euler).

    The loads are held over the step. They do not depend on x or z (translation invariance),
    so the mean-velocity positions make x, z exact for a held load without feeding back. θ
    does feed back (pitch stiffness ω²): there the mean-velocity step would gain energy,
    |det| = 1 + ω²Δt²/2 a step, so θ stays symplectic (README, the Δt ladder).

    wing_force: F_w [N] in world axes at the wing reference point; wing_moment: M_w [N m]
    about it, nose-up positive. u is clamped to the rate limit and φ to its range; the
    elevator's velocity uses the rate actually achieved. Returns the next x_g.
    """
    rate = clamp(u, -gp.elevator_rate_max, gp.elevator_rate_max)
    phi_next = clamp(xg[PHI] + rate * dt, gp.elevator_min, gp.elevator_max)
    phidot = (phi_next - xg[PHI]) / dt
    ve, arm_e = elevator_kinematics(xg, phidot, gp.tail_arm, gp.elevator_arm)
    fe = flat_plate_force(xg[THETA] + xg[PHI], ve, gp.elevator_area, gp.air_density)
    _, _, arm_w = wing_kinematics(xg, gp.wing_arm)
    acc = (wing_force + fe) / gp.mass - ti.Vector([0.0, gp.gravity])
    thetaddot = (cross2(arm_w, wing_force) + cross2(arm_e, fe) + wing_moment) / gp.inertia
    out = xg
    out[XDOT] = xg[XDOT] + acc[0] * dt
    out[ZDOT] = xg[ZDOT] + acc[1] * dt
    out[THETADOT] = xg[THETADOT] + thetaddot * dt
    out[X] = xg[X] + 0.5 * (xg[XDOT] + out[XDOT]) * dt
    out[Z] = xg[Z] + 0.5 * (xg[ZDOT] + out[ZDOT]) * dt
    out[THETA] = xg[THETA] + out[THETADOT] * dt
    out[PHI] = phi_next
    return out
