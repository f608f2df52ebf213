"""Classical unsteady thin-airfoil references, computed independently of the model.

b = c/2 is the semi-chord, k = ωb/U the reduced frequency, s = Ut/b = 2Ut/c.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import integrate, special


def theodorsen(k: float | np.ndarray) -> np.ndarray:
    """Theodorsen's function C(k) = H₁⁽²⁾(k) / (H₁⁽²⁾(k) + i H₀⁽²⁾(k))."""
    k = np.asarray(k, float)
    h1, h0 = special.hankel2(1, k), special.hankel2(0, k)
    return h1 / (h1 + 1j * h0)


def wagner(s: float) -> float:
    """Wagner's function φ(s) from C(k): φ(s) = 1 + (2/π) ∫₀^∞ (F(k) − 1)/k · sin(ks) dk,
    F = Re C (the indicial response of the lift to a step in angle of attack)."""
    if s <= 0:
        return 0.5 if s == 0 else 0.0

    def f(k: float) -> float:
        return (float(np.real(theodorsen(k))) - 1.0) / k

    head, _ = integrate.quad(lambda k: f(k) * math.sin(k * s), 1e-12, 1.0, limit=400)
    tail, _ = integrate.quad(f, 1.0, np.inf, weight="sin", wvar=s, limlst=200)
    return 1.0 + 2.0 / math.pi * (head + tail)


def plunge_lift(k: float) -> complex:
    """Ĉ_L / (ĥ/b) for a plunge z = ĥ e^{iωt} (z up): π k² − 2πi k C(k)
    (apparent mass −πρb² z̈ and circulatory −2πρUb C ż)."""
    c = complex(theodorsen(k))
    return math.pi * k * k - 2j * math.pi * k * c


def pitch_lift(k: float) -> complex:
    """Ĉ_L / α̂ for a pitch α = α̂ e^{iωt} about the quarter chord (a = −½):
    π(ik − k²/2) + 2π C(k)(1 + ik)."""
    c = complex(theodorsen(k))
    return math.pi * (1j * k - 0.5 * k * k) + 2.0 * math.pi * c * (1.0 + 1j * k)


def harmonic_amplitude(t: np.ndarray, y: np.ndarray, omega: float) -> complex:
    """Complex amplitude Y of y ≈ y₀ + Re(Y e^{iωt}) by least squares."""
    a = np.stack([np.ones_like(t), np.cos(omega * t), np.sin(omega * t)], 1)
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    return complex(coef[1], -coef[2])
