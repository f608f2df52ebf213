"""The 2D vortex particle model of a flat-plate wing (paper §III-A): parameters, plate layout,
the influence matrices, the per-pair Biot–Savart kernels, and the planar ring.

Layout along the chord, measured from the leading edge (LE) along e_t (LE → TE):
N_c = N_b + 1 collocation points at s_i = i·c/N_b, N_b bound vortices at the midpoints
s_j = (j + ½)·c/N_b, and the reference positions of the shed vortices, the LEV at s = -δ and
the TEV at s = c + δ. The plate is rigid, so with the shed vortices there the influence matrix
𝒦₀ (paper Eq. system) is constant: it is inverted once per shedding mode on the host
(float64), never per step.

Where the shed vortices go (`VPMParams.shed_offset`): the paper sheds at those fixed offsets,
which does not converge in Δt: the vortex shed in one step stands for a sheet as long as the
flow's travel past the edge over the step, 0.47 c at the planner's 7 m/s and 10 ms, not
0.02 c. The default "convective" rule puts it at a fraction (0.25, Katz & Plotkin's 0.2–0.3)
of that travel, Δt·|ṽ_edge|, per instance and per step: the TEV on the chord's extension, the
LEV along the flow past the LE, turned at least `lev_min_angle` off the chord line. The kernel
corrects the constant inverse for the two moved columns by a rank-2 (Woodbury) update
(`rollout_kernels.solve_surface`). Against Wagner at U·Δt/c = 0.47 this takes the error at
s = 2 from −34% to +3%.

When the LE sheds (`VPMParams.lev_criterion`): the paper sheds the full LEV while |α| > α_crit
and none below. That on/off switch chatters about α_crit and the chatter depends on Δt (the
open-loop perch at 10 and 2.5 ms parted by 20 cm). The default "suction" criterion is the
leading-edge suction parameter of Ramesh et al. (2014) in discrete form: the flow stays
attached while the first bound vortex, the discrete LE singularity, is below its critical
strength Γ_b1,crit = LESP_crit·|v_w|·l_b, and above it the LEV is just strong enough to hold
Γ_b1 there. LESP_crit is that of the steady plate at α_crit (`lesp_critical`), so α_crit
keeps its meaning, and the shed LEV grows continuously from zero.

Unknowns are ordered [Γ_b1 … Γ_bNb, Γ_LEV, Γ_TEV], right-hand sides [c_1 … c_Nc, Kelvin].
Attached, the LEV unknown and the LE no-through-flow row are dropped (leading-edge
singularity allowed); the padded inverse then has a zero LEV row and a zero LE column, so the
kernel applies every mode with the same mat-vec. In SUCTION mode row 0 prescribes Γ_b1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

#: Shedding modes: index into the stacked inverse influence matrices. SEPARATED sheds the LEV
#: that makes the flow leave the LE smoothly (the paper's, above α_crit); SUCTION sheds the
#: LEV that holds the LE suction at its critical value (row 0: Γ_b1 = ±Γ_b1,crit).
ATTACHED, SEPARATED, SUCTION = 0, 1, 2


@dataclass(frozen=True)
class VPMParams:
    """Vortex particle model settings (defaults: DESIGN.md, README)."""

    bound_vortices: int = 20  # N_b
    core_radius_chords: float = 0.02  # r_c / c, regularized kernel core
    shed_offset: Literal["convective", "fixed"] = "convective"  # see the module docstring
    shed_fraction: float = 0.25  # convective: fraction of the flow's travel past the edge
    lev_min_angle: float = math.radians(30.0)  # convective: LEV shed at least this far off
    # the chord line [rad]
    encounter_step_chords: float = 0.04  # wing–ring closing per encounter sub-step / c
    encounter_reach_chords: float = 1.0  # a ring vortex this near the chord starts them / c
    encounter_wake_chords: float = 4.0  # after a cut: sub-steps until the wing has flown
    # this far past the faded ring / c (the wake the encounter shed passes the plate)
    encounter_reserve: int = 256  # wake slots over N_w,max while in encounter sub-steps
    min_det_ratio: float = 0.2  # convective: fall back to the fixed offsets below this
    shed_floor_chords: float = 0.005  # convective: least distance from the edge / c
    shed_cap_chords: float = 0.25  # convective: largest distance / c (far shed vortices
    # barely touch the plate, and LEV and TEV then trade huge opposite Γ for Kelvin)
    shed_offset_chords: float = 0.02  # δ_s / c: the paper's fixed offset (and 𝒦₀'s columns)
    cut_offset_chords: float = 0.02  # a ring is cut where it crosses the chord line offset
    # this far against the normal / c (the paper's 2%)
    decay_rate: float = 0.2  # γ [1/s], Γ ← Γ e^{-γ Δt}
    alpha_crit: float = math.radians(15.0)  # LEV shedding onset (steady α) [rad]
    lev_criterion: Literal["suction", "alpha"] = "suction"  # see the module docstring
    max_wake: int = 60  # N_w,max, merge the two oldest beyond it
    merge_rule: Literal["weighted", "mean"] = "weighted"  # |Γ|-weighted centroid or paper mean
    ref_chord_fraction: float = 0.25  # wing reference point x_w, as a fraction of c from the LE
    max_disturbance_pairs: int = 2  # slots for injected counter-rotating pairs
    wing_model: Literal["vpm", "flat_plate"] = "vpm"
    # Free-vortex pairs Γ/√(r_c⁴ + r⁴) in f32 on the CPU: "fast" (rsqrt estimate + Newton
    # step, ≤ 4.5e-7 relative) or "exact"; f64 and GPUs always exact (`pair_kernel.py`).
    pair_kernel: Literal["fast", "exact"] = "fast"

    @property
    def wake_capacity(self) -> int:
        """Wake slots: N_w,max, the encounter reserve, and the LEV and TEV shed in one step
        before merging."""
        return self.max_wake + self.encounter_reserve + 2


@dataclass(frozen=True)
class PlateLayout:
    """Body-frame positions along the chord [m], measured from the LE along e_t."""

    chord: float
    collocation: np.ndarray  # (N_c,)
    bound: np.ndarray  # (N_b,)
    lev: float
    tev: float
    reference: float  # wing reference point x_w
    core_radius: float  # r_c [m]

    @classmethod
    def build(cls, vpm: VPMParams, chord: float) -> PlateLayout:
        nb = vpm.bound_vortices
        if nb < 2:
            raise ValueError("bound_vortices must be at least 2")
        delta = vpm.shed_offset_chords * chord
        return cls(
            chord=chord,
            collocation=np.arange(nb + 1) * chord / nb,
            bound=(np.arange(nb) + 0.5) * chord / nb,
            lev=-delta,
            tev=chord + delta,
            reference=vpm.ref_chord_fraction * chord,
            core_radius=vpm.core_radius_chords * chord,
        )

    @property
    def panel_length(self) -> float:
        """l_b, the distance between bound vortices [m]."""
        return self.chord / len(self.bound)


def _induced_np(target: np.ndarray, source: np.ndarray, core_radius: float | None) -> np.ndarray:
    """Velocity at target from a unit CCW vortex at source (singular if core_radius is None)."""
    d = target - source
    r2 = d @ d
    denom = r2 if core_radius is None else math.sqrt(core_radius**4 + r2 * r2)
    return np.array([-d[1], d[0]]) / (2.0 * math.pi * denom)


def influence_matrix(layout: PlateLayout, shed_lev: bool) -> np.ndarray:
    """The square system 𝒦 for one shedding mode (rows: no-through-flow, then Kelvin)."""
    # Any orientation gives the same matrix; use θ = 0: e_t = (-1, 0), n = (0, 1).
    at = lambda s: np.array([-s, 0.0])  # noqa: E731
    normal = np.array([0.0, 1.0])
    sources = [(s, None) for s in layout.bound]
    if shed_lev:
        sources.append((layout.lev, layout.core_radius))
    sources.append((layout.tev, layout.core_radius))
    points = layout.collocation if shed_lev else layout.collocation[1:]
    rows = [[_induced_np(at(p), at(s), rc) @ normal for s, rc in sources] for p in points]
    rows.append([1.0] * len(sources))
    return np.array(rows)


def shed_washes(layout: PlateLayout) -> np.ndarray:
    """(2, N_c): normal velocity at each collocation point of a unit LEV and TEV at the fixed
    offsets (the shed columns of 𝒦₀, without the Kelvin row); body-frame constants."""
    at = lambda s: np.array([-s, 0.0])  # noqa: E731
    normal = np.array([0.0, 1.0])
    rc = layout.core_radius
    return np.array(
        [
            [_induced_np(at(p), at(src), rc) @ normal for p in layout.collocation]
            for src in (layout.lev, layout.tev)
        ]
    )


def inverse_influence(layout: PlateLayout) -> np.ndarray:
    """Stacked, padded inverses (3, N_b+2, N_b+2) for [ATTACHED, SEPARATED, SUCTION]
    (float64)."""
    nb = len(layout.bound)
    m = nb + 2
    out = np.zeros((3, m, m))
    separated = influence_matrix(layout, shed_lev=True)
    out[SEPARATED] = np.linalg.inv(separated)
    suction = separated.copy()
    suction[0] = 0.0
    suction[0, 0] = 1.0  # row 0 prescribes Γ_b1
    out[SUCTION] = np.linalg.inv(suction)
    inv_attached = np.linalg.inv(influence_matrix(layout, shed_lev=False))
    keep_unknowns = [*range(nb), nb + 1]  # no LEV
    keep_rows = list(range(1, m))  # no LE collocation row
    out[ATTACHED][np.ix_(keep_unknowns, keep_rows)] = inv_attached
    return out


def lesp_critical(layout: PlateLayout, alpha_crit: float) -> float:
    """LESP_crit = Γ_b1 / (U l_b) of the steady plate at α_crit with attached flow: no-through-
    flow at the collocation points behind the LE, the starting vortex at infinity."""
    at = lambda s: np.array([-s, 0.0])  # noqa: E731  (θ = 0: e_t = (-1, 0), n = (0, 1))
    normal = np.array([0.0, 1.0])
    a = np.array(
        [
            [_induced_np(at(p), at(s), None) @ normal for s in layout.bound]
            for p in layout.collocation[1:]
        ]
    )
    # Unit speed at α: the plate moves along (cos α, -sin α), the air past it at -(that).
    rhs = np.full(len(layout.bound), -math.sin(alpha_crit))
    gamma = np.linalg.solve(a, rhs)
    return abs(gamma[0]) / layout.panel_length


def pair_strength_from_speed(speed: float, separation: float, core_radius: float) -> float:
    """Γ of a counter-rotating pair that self-propels at `speed` with the regularized kernel.

    Each vortex moves the other at Γ d / (2π √(r_c⁴ + d⁴)); point vortices give Γ/(2πd).
    """
    return 2.0 * math.pi * speed * math.sqrt(core_radius**4 + separation**4) / separation


RingModel = Literal["paper_pair", "kelvin_ring"]
CutRule = Literal["none", "fade", "instant"]


def kelvin_ring_circulation(speed: float, radius: float, core_radius: float) -> float:
    """Γ of a thin-cored vortex ring of radius R and core a that translates at `speed`
    (Kelvin: U = Γ/(4πR)·(ln(8R/a) − 1/4))."""
    return 4.0 * math.pi * radius * speed / (math.log(8.0 * radius / core_radius) - 0.25)


def ring_pair(
    model: RingModel, cut: CutRule, speed: float, separation: float, core_radius: float
) -> tuple[float, float, float, bool]:
    """(Γ, drift [m/s], fade time [s], imposed) of the planar pair that stands for a ring of
    diameter d translating at `speed`.

    "paper_pair": the paper's planarization, Γ such that the pair self-propels at `speed`
    (≈ 2πU·d: 13 m²/s for 7.5 m/s and 0.28 m), convected like the wake. "kelvin_ring": a
    real ring's Γ (`kelvin_ring_circulation` with R = d/2 and core a = r_c: ≈ 3.5 m²/s for
    a = 0.15 R), its translation imposed: the plane lacks the ring's curvature, so such a
    pair would self-propel at only Γ/(2πd), and a planar wing would deflect it far more than
    the wing's finite span deflects the ring; it moves at the measured speed, and the wing and
    its wake feel it in full. Cut by the wing, the pair "fade"s out over the time it takes to
    travel its own separation (d/U), a physical time rather than one step; "instant" removes
    it at once (the paper), "none" never.
    """
    if model == "paper_pair":
        gamma = pair_strength_from_speed(speed, separation, core_radius)
        drift, imposed = 0.0, False
    else:
        gamma = kelvin_ring_circulation(speed, separation / 2.0, core_radius)
        drift, imposed = speed, True
    fade = {"none": -1.0, "fade": separation / speed, "instant": 0.0}[cut]
    return gamma, drift, fade, imposed


@dataclass(frozen=True)
class Ring:
    """A vortex ring fired at the glider, as the model sees it: its characterization (speed,
    diameter d = the pair's separation, core), where its centre is and where it travels
    (`direction` [rad]), and how it is planarized (`ring_pair`)."""

    center: tuple[float, float]
    direction: float
    separation: float
    speed: float
    core_radius: float | None = None  # None: the wake's
    model: RingModel = "paper_pair"
    cut: CutRule = "fade"

    def at(self, center: tuple[float, float]) -> Ring:
        """The same ring with its centre at `center`."""
        return replace(self, center=(float(center[0]), float(center[1])))

    def after(self, seconds: float) -> Ring:
        """The ring `seconds` later, flown free at its speed (a pair with imposed translation
        moves exactly so; the paper's pair self-propels at it)."""
        travel = self.speed * seconds
        return self.at(
            (
                self.center[0] + travel * math.cos(self.direction),
                self.center[1] + travel * math.sin(self.direction),
            )
        )


def pair_positions(
    center: tuple[float, float], direction: float, separation: float
) -> tuple[np.ndarray, np.ndarray]:
    """Positions of the +Γ and -Γ vortices of a pair travelling along angle `direction` [rad].

    The +Γ (CCW) vortex sits at center + d/2 ẑ×ê so that the pair moves along ê.
    """
    e = np.array([math.cos(direction), math.sin(direction)])
    side = np.array([-e[1], e[0]]) * (separation / 2.0)
    c = np.asarray(center, dtype=float)
    return c + side, c - side
