"""`vpm validate theory`: the model against classical aerodynamics (references in `theory.py`,
computed independently of the model), each case a row (case, quantity, model, reference,
error, tolerance, pass).

Reference discretization (README): N_b = 20, U·Δt/c = 0.05, core = 0.02 c, no decay, no
LEV (small angles). Its errors are first order: they halve when N_b, Δt, the offset and the
core are refined together, which the convergence rows check. The operating point rows repeat
Wagner and Theodorsen at the planner's U·Δt/c = 0.47 (7 m/s, 10 ms) and at 0.2 with the
default model; the Δt-convergence rows compare the glider's own flights (the open-loop perch,
with and without a ring) and a ring's impulse on a prescribed plate at 10, 5 and 2.5 ms; with
a ring, as the mean over 9 aims within ±2 cm (`RING_AIMS`: one encounter is ill-conditioned
in the aim, the mean is a smooth functional of it). `--dt-ladder` adds the open-loop perch
from 10 ms down to 0.156 ms against the finest (`dt_ladder`): the model's Δt → 0 limit
against which 2.5 ms is only a nearer step. Rows marked `gate=False` are measured
against the issue's target but do not fail the command (the paper's pair in free flight, which
the issue only asks to report, and the ladder: README).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from . import theory
from .glider import THETA, THETADOT, XDOT, ZDOT, GliderParams, X, Z
from .missions import Mission, load_mission
from .model import Ring, VPMParams
from .rollout import Simulator
from .scenarios import elevator_rates, impulsive_start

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
    gate: bool = True  # False: reported against its target, not a pass/fail check


@dataclass
class TheoryReport:
    rows: list[Row] = field(default_factory=list)
    wagner: dict = field(default_factory=dict)  # s, model C_N ratio, φ(s)
    theodorsen: dict = field(default_factory=dict)  # motion → k, model, reference (complex)

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.rows if r.gate)

    def add(self, case, quantity, model, reference, error, tolerance, note="", gate=True):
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
                gate,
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
    model: VPMParams | None = None,
):
    """Impulsive start at α, offset = core = frac·c: s = 2Ut/c (T,), the normal-force
    coefficient C_N (T,), the result and the simulator. With `model`, that model at
    U·Δt/c = cfl instead (the other settings unused)."""
    c = glider.chord
    steps = int(round(s_end / 2 / cfl)) + 1
    sim = (
        _sim(glider, n_b, frac, cfl, 2 * steps + 2, alpha_crit_deg, shed_offset)
        if model is None
        else Simulator(glider, model, cfl * c / U)
    )
    a = math.radians(alpha_deg)
    kin = impulsive_start(U, a, steps, sim.dt)
    res = sim.rollout(sim.initial_state(kin[0]), kinematics=kin)
    n = np.array([-math.sin(a), math.cos(a)])
    q = 0.5 * glider.air_density * U**2 * c * glider.span
    return 2 * U * np.arange(steps) * sim.dt / c, res.force[0] @ n / q, res, sim


def wagner_run(glider, n_b=20, frac=0.02, cfl=0.05, s_end=50.0, alpha_deg=5.0, model=None):
    """Impulsive start: s (T,), C_N / (2π sinα cosα) (T,), the result and the simulator."""
    s, cn, res, sim = impulsive_run(glider, alpha_deg, n_b, frac, cfl, s_end, model=model)
    a = math.radians(alpha_deg)
    return s, cn / (2 * math.pi * math.sin(a) * math.cos(a)), res, sim


def harmonic_run(
    glider, motion: str, k: float, n_b=20, frac=0.02, cfl=0.05, model: VPMParams | None = None
) -> complex:
    """Ĉ_L / (ĥ/b) (plunge) or Ĉ_L / α̂ (pitch about c/4) of the model, the last period of
    3 (k > 0.2) or 2 (k ≤ 0.2: the wake's start has left by then; 2, 3 and 5 periods agree to
    0.1% at k = 0.2) (with `model`: that model at U·Δt/c = cfl)."""
    c, b = glider.chord, glider.chord / 2
    periods = 3 if k > 0.2 else 2
    sim = (
        _sim(glider, n_b, frac, cfl, 1200)
        if model is None
        else Simulator(glider, model, cfl * c / U)
    )
    om = k * U / b
    steps = int(round(periods * 2 * math.pi / om / sim.dt))
    t = np.arange(steps) * sim.dt
    kin = np.zeros((steps, 7))
    kin[:, X], kin[:, XDOT] = U * t, U
    if motion == "plunge":
        amp = 0.01 * b
        kin[:, Z], kin[:, ZDOT] = amp * np.sin(om * t), amp * om * np.cos(om * t)
        scale = amp / b
    else:
        amp = math.radians(1.0)
        kin[:, THETA], kin[:, THETADOT] = amp * np.sin(om * t), amp * om * np.cos(om * t)
        scale = amp
    res = sim.rollout(sim.initial_state(kin[0]), kinematics=kin)
    cl = res.force[0, :, 1] / (0.5 * glider.air_density * U**2 * c * glider.span)
    last = t > t[-1] - 2 * math.pi / om
    y = theory.harmonic_amplitude(t[last], cl[last], om)
    return y / (-1j * scale)  # sin ωt has the complex amplitude −i


def _nearest(s: np.ndarray, ratio: np.ndarray, sv: float) -> tuple[float, float, float]:
    """(s, model, φ(s)) at the sample nearest to s = sv."""
    i = int(np.argmin(abs(s - sv)))
    return float(s[i]), float(ratio[i]), theory.wagner(float(s[i]))


def operating_point(rep: TheoryReport, g: GliderParams, cfls=(0.2, 0.47)) -> None:
    """Wagner and Theodorsen (k = 0.2, 0.5) at the planner's U·Δt/c with the default model:
    Wagner within 8 / 4 / 2 / 2 % at s = 2, 4, 10, 20; amplitude 5 % (U·Δt/c = 0.2) or
    10 % (0.47), phase 5°. At 0.47 one step is s = 0.94: errors are taken at the nearest
    sample against φ at that sample. The model is `VPMParams()` as it is (decay, N_w,max,
    α_crit and the suction LEV criterion included), only Δt set."""
    for cfl in cfls:
        s, ratio, _, _ = wagner_run(g, cfl=cfl, s_end=21.0, model=VPMParams())
        for sv, tol in ((2.0, 0.08), (4.0, 0.04), (10.0, 0.02), (20.0, 0.02)):
            s_at, m, phi = _nearest(s, ratio, sv)
            rep.add(
                f"operating point U·Δt/c={cfl:g}, Wagner",
                f"C_N/C_N,steady at s={s_at:.2f}",
                m,
                phi,
                m / phi - 1,
                tol,
                "tolerances of the issue",
            )
        amp_tol = 0.05 if cfl <= 0.2 else 0.10
        for motion, ref_fn in (("plunge", theory.plunge_lift), ("pitch", theory.pitch_lift)):
            for k in (0.2, 0.5):
                y, r = harmonic_run(g, motion, k, cfl=cfl, model=VPMParams()), ref_fn(k)
                case = f"operating point U·Δt/c={cfl:g}, Theodorsen {motion}"
                rep.add(
                    case, f"|C_L| ratio at k={k:g}", abs(y), abs(r), abs(y) / abs(r) - 1, amp_tol
                )
                dphi = math.degrees(np.angle(y / r))
                rep.add(
                    case,
                    f"C_L phase [deg] at k={k:g}",
                    math.degrees(np.angle(y)),
                    math.degrees(np.angle(r)),
                    dphi,
                    5.0,
                )


#: Δt of the convergence runs; N_w,max scales with 1/Δt so the wake spans the same time.
CONVERGENCE_DT = (0.01, 0.005, 0.0025)


#: The ring of the Δt-convergence rows, fired at t = 0.05 s: the paper's characterization
#: (7.5 m/s, d = 0.28 m) from 2.5 m below the path, where the open-loop perch meets it in its
#: pull-up. Fixed here, not taken from a mission's disturbance section, so the rows keep
#: testing an encounter when the missions' rings move.
CONVERGENCE_RING = Ring((2.5, -2.5), math.pi / 2, 0.28, 7.5)


def _wake_for(dt: float) -> int:
    return int(round(60 * 0.01 / dt))


def _open_loop(dt: float, duration: float, mission: Mission | None, n: int):
    """(simulator with N_w,max scaled with 1/Δt, the mission's elevator schedule over
    `duration`, n instances at the mission's initial state) of the open-loop perch."""
    m = mission or load_mission("perch.yaml")
    sim = Simulator(m.glider.params(), replace(m.model.params(), max_wake=_wake_for(dt)), dt)
    u = elevator_rates(m.simulation.elevator_rate_schedule, int(round(duration / dt)), dt)
    x0 = np.tile(np.asarray(m.simulation.initial_state, float), (n, 1))
    return sim, u, sim.initial_state(x0)


def open_loop_perch(
    dt: float,
    ring: Ring | None = None,
    mission: Mission | None = None,
    aims: tuple[float, ...] | None = None,
):
    """The open-loop perch (the mission's elevator schedule, 0.77 s) at Δt with N_w,max
    scaled; the ring fired at the disturbance's inject time. Returns the final glider state,
    or with `aims` (and a ring) the mean final state over the ring moved by each along x."""
    offsets = np.zeros(1) if aims is None or ring is None else np.asarray(aims, float)
    sim, u, state = _open_loop(dt, 0.77, mission, len(offsets))
    k0 = int(round(0.05 / dt))
    sim.rollout(state, u[:k0])
    if ring is not None:
        _inject_at(sim, state, ring, offsets)
    sim.rollout(state, u[k0:])
    return state.glider.mean(axis=0)


#: The Δt ladder of the open-loop perch (`vpm validate theory --dt-ladder`): its states at
#: the end of the pull-up (t = 0.5 s, α ≈ 25°) and at the end (0.77 s, after the tumble),
#: each step against the finest; each state the mean over 9 launch speeds within ±2 mm/s
#: (below ~1 ms one flight's end is ill-conditioned: ±2 mm/s moved it by 9 cm at 0.3125 ms).
LADDER_DT = (0.01, 0.005, 0.0025, 0.00125, 0.000625, 0.0003125, 0.00015625)
LADDER_TIMES = (0.5, 0.77)
LADDER_LAUNCH = tuple(np.linspace(-0.002, 0.002, 9))


def open_loop_states(
    dt: float,
    times: tuple[float, ...],
    mission: Mission | None = None,
    launch: tuple[float, ...] = (0.0,),
) -> np.ndarray:
    """The open-loop perch without a ring (N_w,max scaled with 1/Δt), flown from the
    mission's initial state with ẋ₀ changed by each of `launch` [m/s]: the glider states at
    `times` [s], (len(launch), len(times), 7)."""
    sim, u, state = _open_loop(dt, max(times), mission, len(launch))
    state.glider[:, XDOT] += np.asarray(launch, float)
    traj = sim.rollout(state, u).traj
    return traj[:, [int(round(t / dt)) for t in times]]


def dt_ladder(rep: TheoryReport, mission: Mission | None = None) -> None:
    """The open-loop perch at each `LADDER_DT` against the finest, at each of `LADDER_TIMES`,
    reported against the model-step issue's targets (5 cm, 0.1 rad), which the issue sets
    against 2.5 ms only (`convergence_in_dt`)."""
    runs = {dt: open_loop_states(dt, LADDER_TIMES, mission, LADDER_LAUNCH) for dt in LADDER_DT}
    finest = LADDER_DT[-1]
    for i, t in enumerate(LADDER_TIMES):
        ref, ref_spread = runs[finest][:, i].mean(axis=0), runs[finest][:, i].std(axis=0)
        case = f"Δt ladder, open-loop perch at t = {t:g} s, mean over 9 launches ±2 mm/s"
        for dt in LADDER_DT[:-1]:
            s, spread = runs[dt][:, i].mean(axis=0), runs[dt][:, i].std(axis=0)
            against = f"{dt * 1000:g} vs {finest * 1000:g} ms"
            rep.add(
                case,
                f"position, {against} [m]",
                s[X],
                ref[X],
                float(np.hypot(*(s[:2] - ref[:2]))),
                0.05,
                f"x, z = ({s[X]:.3f}, {s[Z]:.3f}) vs ({ref[X]:.3f}, {ref[Z]:.3f}) m;"
                f" launches' spread x, z ± {spread[X] * 100:.1f}, {spread[Z] * 100:.1f} cm"
                f" (the finest's ± {ref_spread[X] * 100:.1f}, {ref_spread[Z] * 100:.1f})",
                gate=False,
            )
            rep.add(
                case,
                f"pitch, {against} [rad]",
                s[THETA],
                ref[THETA],
                float(s[THETA] - ref[THETA]),
                0.1,
                f"launches' spread ± {spread[THETA]:.3f} rad"
                f" (the finest's ± {ref_spread[THETA]:.3f})",
                gate=False,
            )


def _inject_at(sim: Simulator, state, ring: Ring, offsets: np.ndarray) -> None:
    """Inject `ring` into every instance, instance i's moved by offsets[i] along x."""
    free = state.disturbance_active[0] == 0
    sim.inject(state, ring)
    q = int(np.argmax(free))
    state.vortices[:, 0, 2 * q : 2 * q + 2] += offsets[:, None]


#: Aim offsets [m] (along x) of the rows with a ring: a single encounter is ill-conditioned
#: (0.2 mm of aim moved the 10 ms impulse by 18% before the encounter was converged; ±1 cm of
#: aim moves the open-loop perch's final pitch by up to 0.14 rad, ±5% of ring speed by
#: 0.18 rad), so the rows take the mean over 9 aims within ±2 cm.
RING_AIMS = tuple(np.linspace(-0.02, 0.02, 9))


def ring_impulse(
    dt: float,
    ring: Ring,
    glider: GliderParams,
    vpm: VPMParams,
    aims: tuple[float, ...] | None = None,
) -> np.ndarray:
    """The ring's impulse on a prescribed plate, ∫(F_ring − F_no ring) dt [N s]: the plate
    translates at 7 m/s at 10° pitch and the ring, fired at t = 0.05 s, meets it at mid-chord.
    (2,), or with `aims` one row per aim, the ring moved by that much along x: (len(aims), 2)."""
    sim = Simulator(glider, replace(vpm, max_wake=_wake_for(dt)), dt)
    steps = int(round(0.6 / dt))
    kin = impulsive_start(U, math.radians(10.0), steps, dt)
    k0 = int(round(0.05 / dt))
    offsets = np.zeros(1) if aims is None else np.asarray(aims, float)
    forces = []
    for r in (None, ring):
        state = sim.initial_state(np.repeat(kin[:1], len(offsets), axis=0))
        first = sim.rollout(state, kinematics=kin[:k0])
        if r is not None:
            _inject_at(sim, state, r, offsets)
        second = sim.rollout(state, kinematics=kin[k0:])
        forces.append(np.concatenate([first.force, second.force], axis=1))
    imp = (forces[1] - forces[0]).sum(axis=1) * dt
    return imp[0] if aims is None else imp


def convergence_in_dt(rep: TheoryReport, mission: Mission | None = None) -> None:
    """The glider's own flights and a ring's impulse at 10 ms against 2.5 ms (N_w,max scaled)."""
    m = mission or load_mission("perch.yaml")
    rings = {
        "paper's planarized pair": replace(CONVERGENCE_RING, core_radius=0.03, model="paper_pair"),
        "Kelvin ring (a = 0.15 R)": replace(
            CONVERGENCE_RING, core_radius=0.021, model="kelvin_ring"
        ),
    }
    targets = {None: (0.05, 0.1), "Kelvin ring (a = 0.15 R)": (0.10, 0.2)}
    # The paper's pair is chaotic in free flight (README): reported against the target only.
    reported_only = "paper's planarized pair"
    for name, ring in [(None, None), *rings.items()]:
        coarse, fine = (
            open_loop_perch(dt, ring, m, RING_AIMS)
            for dt in (CONVERGENCE_DT[0], CONVERGENCE_DT[-1])
        )
        pos_tol, th_tol = targets.get(name, (0.10, 0.2))
        case = "Δt convergence, open-loop perch" + (
            "" if name is None else f" + {name}, mean over 9 aims ±2 cm"
        )
        dpos = float(np.hypot(*(coarse[:2] - fine[:2])))
        rep.add(
            case,
            "final position, 10 vs 2.5 ms [m]",
            coarse[X],
            fine[X],
            dpos,
            pos_tol,
            f"x, z = ({coarse[X]:.3f}, {coarse[Z]:.3f}) vs ({fine[X]:.3f}, {fine[Z]:.3f}) m",
            name != reported_only,
        )
        rep.add(
            case,
            "final pitch, 10 vs 2.5 ms [rad]",
            coarse[THETA],
            fine[THETA],
            float(coarse[THETA] - fine[THETA]),
            th_tol,
            "",
            name != reported_only,
        )
    g, vpm = m.glider.params(), m.model.params()
    t_hit = 0.05 + 2.5 / CONVERGENCE_RING.speed  # the ring's centre reaches z = 0 ...
    x_mid = U * t_hit - (0.5 - vpm.ref_chord_fraction) * g.chord  # ... at the plate's mid-chord
    for name, ring in rings.items():
        r = ring.at((x_mid, -2.5))
        shots = {dt: ring_impulse(dt, r, g, vpm, RING_AIMS) for dt in CONVERGENCE_DT}
        imp = {dt: j.mean(axis=0) for dt, j in shots.items()}
        ref = imp[CONVERGENCE_DT[-1]]
        for dt in CONVERGENCE_DT[:-1]:
            rel = float(np.linalg.norm(imp[dt] - ref) / np.linalg.norm(ref))
            spread = shots[dt][:, 1].std()
            rep.add(
                f"Δt convergence, ring impulse on a prescribed plate, {name}",
                f"mean over 9 aims ±2 cm: |J({dt * 1000:g} ms) − J(2.5 ms)| / |J(2.5 ms)|",
                float(np.linalg.norm(imp[dt])),
                float(np.linalg.norm(ref)),
                rel,
                0.2,
                f"J = ({imp[dt][0]:+.3f}, {imp[dt][1]:+.3f}) vs ({ref[0]:+.3f}, {ref[1]:+.3f}) N s;"
                f" single aims J_z ± {spread:.2f}",
            )


def run_theory(
    glider: GliderParams | None = None, quick: bool = False, ladder: bool = False
) -> TheoryReport:
    """All classical cases (f64 expected). `quick` keeps one k per motion (for tests);
    `ladder` adds the open-loop perch's Δt ladder (`dt_ladder`, minutes)."""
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
    rep.add(  # a check of the discretization, not of thin-airfoil theory's c/4
        f"steady, the N_b = {nb} layout (s=50)",
        "centre of pressure x_cp/c",
        x_cp / g.chord,
        0.25 + 0.25 / nb,
        x_cp / g.chord - (0.25 + 0.25 / nb),
        0.005,
        "the lumped-vortex layout's own c/4 + c/(4N_b); thin-airfoil c/4 only as N_b → ∞",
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
    # After each whole step, cut, fade, convection and merging included (the kernel's own
    # total is taken right after the solve, which makes it zero by construction).
    resid = 0.0
    for k in range(u.shape[1]):
        kel.rollout(stk, u[:, k : k + 1])
        resid = max(resid, float(np.abs(stk.total_circulation()).max()))
    rep.add(
        "Kelvin (decay, merging, LEV, pair)",
        "max |Σ Γ| after each of 100 steps [m²/s]",
        resid,
        0.0,
        resid,
        1e-9,
        "float64 round-off",
    )
    operating_point(rep, g)
    if not quick:
        convergence_in_dt(rep)
    if ladder:
        dt_ladder(rep)
    return rep
