"""The 2D vortex particle model of a flat-plate wing (paper §III-A): parameters, plate layout,
the constant influence matrix and the per-pair Biot–Savart kernels.

Layout along the chord, measured from the leading edge (LE) along e_t (LE → TE):
N_c = N_b + 1 collocation points at s_i = i·c/N_b, N_b bound vortices at the midpoints
s_j = (j + ½)·c/N_b, the LEV shed at s = -δ and the TEV at s = c + δ. The plate is rigid and
the shed positions fixed in the body frame, so the influence matrix 𝒦 (paper Eq. system) is
constant: it is inverted once per shedding mode on the host (float64), never per step.

Unknowns are ordered [Γ_b1 … Γ_bNb, Γ_LEV, Γ_TEV], right-hand sides [c_1 … c_Nc, Kelvin].
Below α_crit the LEV unknown and the LE no-through-flow row are dropped (attached flow,
leading-edge singularity allowed); the padded inverse then has a zero LEV row and a zero
LE column, so the kernel applies either mode with the same mat-vec.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

#: Shedding modes: index into the stacked inverse influence matrices.
ATTACHED, SEPARATED = 0, 1


@dataclass(frozen=True)
class VPMParams:
    """Vortex particle model settings (defaults: DESIGN.md, README)."""

    bound_vortices: int = 20  # N_b
    core_radius_chords: float = 0.02  # r_c / c, regularized kernel core
    shed_offset_chords: float = 0.02  # δ_s / c, LEV/TEV offset from the edges
    decay_rate: float = 0.2  # γ [1/s], Γ ← Γ e^{-γ Δt}
    alpha_crit: float = math.radians(15.0)  # LEV shed while |α| > α_crit [rad]
    max_wake: int = 60  # N_w,max, merge the two oldest beyond it
    merge_rule: Literal["weighted", "mean"] = "weighted"  # |Γ|-weighted centroid or paper mean
    ref_chord_fraction: float = 0.25  # wing reference point x_w, as a fraction of c from the LE
    max_disturbance_pairs: int = 2  # slots for injected counter-rotating pairs
    wing_model: Literal["vpm", "flat_plate"] = "vpm"

    @property
    def wake_capacity(self) -> int:
        """Wake slots: N_w,max plus the LEV and TEV shed in one step before merging."""
        return self.max_wake + 2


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


def inverse_influence(layout: PlateLayout) -> np.ndarray:
    """Stacked, padded inverses (2, N_b+2, N_b+2) for [ATTACHED, SEPARATED] (float64)."""
    nb = len(layout.bound)
    m = nb + 2
    out = np.zeros((2, m, m))
    out[SEPARATED] = np.linalg.inv(influence_matrix(layout, shed_lev=True))
    inv_attached = np.linalg.inv(influence_matrix(layout, shed_lev=False))
    keep_unknowns = [*range(nb), nb + 1]  # no LEV
    keep_rows = list(range(1, m))  # no LE collocation row
    out[ATTACHED][np.ix_(keep_unknowns, keep_rows)] = inv_attached
    return out


def pair_strength_from_speed(speed: float, separation: float, core_radius: float) -> float:
    """Γ of a counter-rotating pair that self-propels at `speed` with the regularized kernel.

    Each vortex moves the other at Γ d / (2π √(r_c⁴ + d⁴)); point vortices give Γ/(2πd).
    """
    return 2.0 * math.pi * speed * math.sqrt(core_radius**4 + separation**4) / separation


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
