"""`vpm validate theory`: the model against classical aerodynamics (references in `theory.py`,
computed independently of the model), each case a row (case, quantity, model, reference,
error, tolerance, pass).

Reference discretization (README): N_b = 20, U·Δt/c = 0.05, shed offset = core = 0.02 c,
no decay, no LEV (small angles). Its errors are first order: they halve when N_b, Δt, the
offset and the core are refined together, which the convergence rows check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import theory
from .glider import GliderParams
from .model import VPMParams
from .rollout import Simulator
from .scenarios import impulsive_start

U = 7.0
WAGNER_S = (2.0, 4.0, 6.0, 10.0, 20.0, 50.0)
WAGNER_TOL = {2.0: 0.08, 4.0: 0.04, 6.0: 0.04, 10.0: 0.02, 20.0: 0.02, 50.0: 0.02}
K_VALUES = (0.1, 0.25, 0.5, 1.0)


@dataclass
class Row:
    case: str
    quantity: str
    model: float
    reference: float
    error: float
    tolerance: float
    ok: bool
    note: str = ""


@dataclass
class TheoryReport:
    rows: list[Row] = field(default_factory=list)
    wagner: dict = field(default_factory=dict)  # s, model C_N ratio, φ(s)
    theodorsen: dict = field(default_factory=dict)  # motion → k, model, reference (complex)

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.rows)

    def add(self, case, quantity, model, reference, error, tolerance, note=""):
        self.rows.append(
            Row(
                case,
                quantity,
                float(model),
                float(reference),
                float(error),
                float(tolerance),
                bool(abs(error) <= tolerance),
                note,
            )
        )


def _sim(
    glider: GliderParams,
    n_b: int,
    frac: float,
    cfl: float,
    max_wake: int,
    alpha_crit_deg=60.0,
    shed_offset="convective",
) -> Simulator:
    vpm = VPMParams(
        shed_offset=shed_offset,
        bound_vortices=n_b,
        core_radius_chords=frac,
        shed_offset_chords=frac,
        decay_rate=0.0,
        alpha_crit=math.radians(alpha_crit_deg),
        max_wake=max_wake,
    )
    return Simulator(glider, vpm, cfl * glider.chord / U)


def impulsive_run(
    glider,
    alpha_deg=5.0,
    n_b=20,
    frac=0.02,
    cfl=0.05,
    s_end=50.0,
    alpha_crit_deg=60.0,
    shed_offset="convective",
):
    """Impulsive start at α, offset = core = frac·c: s = 2Ut/c (T,), the normal-force
    coefficient C_N (T,), the result and the simulator."""
    c = glider.chord
    steps = int(round(s_end / 2 / cfl)) + 1
    sim = _sim(glider, n_b, frac, cfl, 2 * steps + 2, alpha_crit_deg, shed_offset)
    a = math.radians(alpha_deg)
    kin = impulsive_start(U, a, steps, sim.dt)
    res = sim.rollout(sim.initial_state(kin[0]), kinematics=kin)
    n = np.array([-math.sin(a), math.cos(a)])
    q = 0.5 * glider.air_density * U**2 * c * glider.span
    return 2 * U * np.arange(steps) * sim.dt / c, res.force[0] @ n / q, res, sim


def wagner_run(glider, n_b=20, frac=0.02, cfl=0.05, s_end=50.0, alpha_deg=5.0):
    """Impulsive start: s (T,), C_N / (2π sinα cosα) (T,), the result and the simulator."""
    s, cn, res, sim = impulsive_run(glider, alpha_deg, n_b, frac, cfl, s_end)
    a = math.radians(alpha_deg)
    return s, cn / (2 * math.pi * math.sin(a) * math.cos(a)), res, sim


def harmonic_run(glider, motion: str, k: float, n_b=20, frac=0.02, cfl=0.05) -> complex:
    """Ĉ_L / (ĥ/b) (plunge) or Ĉ_L / α̂ (pitch about c/4) of the model, last of 3 periods."""
    c, b = glider.chord, glider.chord / 2
    periods = 3 if k > 0.2 else 2
    sim = _sim(glider, n_b, frac, cfl, 1200)
    om = k * U / b
    steps = int(round(periods * 2 * math.pi / om / sim.dt))
    t = np.arange(steps) * sim.dt
    kin = np.zeros((steps, 7))
    kin[:, 0], kin[:, 4] = U * t, U
    if motion == "plunge":
        amp = 0.01 * b
        kin[:, 1], kin[:, 5] = amp * np.sin(om * t), amp * om * np.cos(om * t)
        scale = amp / b
    else:
        amp = math.radians(1.0)
        kin[:, 2], kin[:, 6] = amp * np.sin(om * t), amp * om * np.cos(om * t)
        scale = amp
    res = sim.rollout(sim.initial_state(kin[0]), kinematics=kin)
    cl = res.force[0, :, 1] / (0.5 * glider.air_density * U**2 * c * glider.span)
    last = t > t[-1] - 2 * math.pi / om
    y = theory.harmonic_amplitude(t[last], cl[last], om)
    return y / (-1j * scale)  # sin ωt has the complex amplitude −i


def run_theory(glider: GliderParams | None = None, quick: bool = False) -> TheoryReport:
    """All classical cases (f64 expected). `quick` keeps one k per motion (for tests)."""
    g = glider or GliderParams()
    rep = TheoryReport()
    # Wagner (impulsive start at α = 5°) and the steady limit.
    s, ratio, res, sim = wagner_run(g)
    phi = {sv: theory.wagner(sv) for sv in WAGNER_S}
    rep.wagner = {
        "s": s,
        "model": ratio,
        "phi": np.array([theory.wagner(x) for x in s[::10]]),
        "s_phi": s[::10],
    }
    for sv in WAGNER_S:
        m = ratio[np.argmin(abs(s - sv))]
        rep.add(
            "Wagner, impulsive start α=5°",
            f"C_N/C_N,steady at s={sv:g}",
            m,
            phi[sv],
            m / phi[sv] - 1,
            WAGNER_TOL[sv],
            "tolerances of the issue",
        )
    a = math.radians(5.0)
    gamma_ref = math.pi * U * g.chord * math.sin(a) * phi[50.0]
    rep.add(
        "steady thin airfoil (s=50)",
        "Γ_B / (πUc sinα φ(50))",
        res.bound_circulation[0, -1],
        gamma_ref,
        res.bound_circulation[0, -1] / gamma_ref - 1,
        0.02,
        "flat plate Γ = πUc sinα, still φ(50) = 0.977 of it",
    )
    n = np.array([-math.sin(a), math.cos(a)])
    x_cp = sim.layout.reference - res.moment[0, -1] / (res.force[0, -1] @ n)
    nb = sim.vpm.bound_vortices
    rep.add(
        "steady thin airfoil (s=50)",
        "centre of pressure x_cp/c",
        x_cp / g.chord,
        0.25 + 0.25 / nb,
        x_cp / g.chord - (0.25 + 0.25 / nb),
        0.005,
        "c/4 + c/(4N_b) for this layout (c/4 as N_b → ∞)",
    )
    # Theodorsen: harmonic plunge and pitch about c/4.
    ks = (0.5,) if quick else K_VALUES
    for motion, ref_fn in (("plunge", theory.plunge_lift), ("pitch", theory.pitch_lift)):
        models, refs = [], []
        for k in ks:
            y, r = harmonic_run(g, motion, k), ref_fn(k)
            models.append(y)
            refs.append(r)
            omega_dt = 2 * k * U / g.chord * 0.05 * g.chord / U
            amp_tol = 0.02 + omega_dt / 2
            rep.add(
                f"Theodorsen {motion}",
                f"|C_L| ratio at k={k:g}",
                abs(y),
                abs(r),
                abs(y) / abs(r) - 1,
                amp_tol,
                f"2% + ωΔt/2 = {100 * amp_tol:.0f}%",
            )
            dphi = math.degrees(np.angle(y / r))
            rep.add(
                f"Theodorsen {motion}",
                f"C_L phase [deg] at k={k:g}",
                math.degrees(np.angle(y)),
                math.degrees(np.angle(r)),
                dphi,
                3.0,
                "3°",
            )
        rep.theodorsen[motion] = {
            "k": np.array(ks),
            "model": np.array(models),
            "reference": np.array(refs),
        }
    # Convergence: errors halve when N_b, Δt, offset and core are refined together.
    coarse = harmonic_run(g, "pitch", 1.0) / theory.pitch_lift(1.0)
    fine = harmonic_run(g, "pitch", 1.0, n_b=40, frac=0.01, cfl=0.025) / theory.pitch_lift(1.0)
    e0, e1 = abs(abs(coarse) - 1), abs(abs(fine) - 1)
    rep.add(
        "convergence (N_b, Δt, offset, core ×2 finer)",
        "Theodorsen pitch k=1 |C_L| error ratio",
        e1,
        e0,
        e1 / e0,
        0.7,
        "fine/coarse ≤ 0.7 (first order: 0.5)",
    )
    s2, r2, _, _ = wagner_run(g, n_b=40, frac=0.01, cfl=0.025, s_end=10.0)
    for sv in (2.0, 10.0):
        ec = abs(ratio[np.argmin(abs(s - sv))] / phi[sv] - 1)
        ef = abs(r2[np.argmin(abs(s2 - sv))] / phi[sv] - 1)
        rep.add(
            "convergence (N_b, Δt, offset, core ×2 finer)",
            f"Wagner error ratio at s={sv:g}",
            ef,
            ec,
            ef / ec,
            0.8,
            "fine/coarse ≤ 0.8",
        )
    # The free pair and Kelvin's theorem.
    pair = Simulator(g, VPMParams(decay_rate=0.0, max_wake=400), 0.002)
    st = pair.initial_state(np.zeros(7))
    d, gam = 0.28, 2.0
    st.inject_pair((100.0, 0.0), math.pi / 2, d, gam, pair.layout.core_radius)
    z0 = st.vortex_z[0, :2].mean()
    pair.rollout(st, kinematics=np.zeros((200, 7)))
    speed = (st.vortex_z[0, :2].mean() - z0) / (200 * 0.002)
    ref_speed = gam / (2 * math.pi * d)
    rep.add(
        "counter-rotating pair, r_c ≪ d",
        "self-propelled speed [m/s]",
        speed,
        ref_speed,
        speed / ref_speed - 1,
        0.01,
        "Γ/(2πd)",
    )
    kel = Simulator(g, VPMParams(decay_rate=0.5, max_wake=20), 0.01)
    x0 = np.tile([0.0, 0.0, 0.0, 0.0, 7.0, 0.0, 0.0], (4, 1))
    u = np.full((4, 100), -3.0)
    u[:, 30:] = np.linspace(-5, 5, 4)[:, None]
    stk = kel.initial_state(x0)
    stk.inject_pair((2.0, -0.6), math.pi / 2, 0.28, 3.0, 0.03)
    rk = kel.rollout(stk, u)
    resid = float(np.abs(rk.total_circulation).max())
    rep.add(
        "Kelvin (decay, merging, LEV, pair)",
        "max |Σ Γ| over 100 steps [m²/s]",
        resid,
        0.0,
        resid,
        1e-9,
        "float64 round-off",
    )
    return rep
