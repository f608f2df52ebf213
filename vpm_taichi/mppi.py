"""Trajectory optimization of the perch by MPPI (paper §IV-A) over batched VPM rollouts.

`MPPI` is generic: it samples K control sequences ξ_i ~ N(μ, Σ) (Σ = σ² I), asks a
`cost_fn` for their costs J_i, and returns μ' = Σ w_i ξ_i with w_i ∝ e^{-(J_i - J_min)/λ}.
Sample 0 is μ itself, so an iteration never loses the mean it started from. Inputs are
clipped to the elevator-rate limits before they are rolled out; the angle limits act inside
the rollout.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class MPPIConfig:
    """samples K, iterations per replan, temperature λ, noise σ [rad/s] per step, seed;
    noise_smoothing_steps: moving-average window [steps] of the noise (1 = white), rescaled
    to σ. The defaults are the mission's (`missions.PlannerSection` takes them from here)."""

    samples: int = 256
    iterations: int = 3
    temperature: float = 0.05
    noise_std: float = 3.0
    seed: int = 0
    noise_smoothing_steps: int = 5


@dataclass
class MPPIIteration:
    """One iteration: the samples (K, T), their costs (K,), and the weights (K,)."""

    samples: np.ndarray
    costs: np.ndarray
    weights: np.ndarray

    @property
    def mean_cost(self) -> float:
        """Cost of the mean the iteration started from (sample 0)."""
        return float(self.costs[0])


@dataclass
class MPPIResult:
    mean: np.ndarray  # (T,) the optimized control sequence μ
    iterations: list[MPPIIteration] = field(default_factory=list)

    @property
    def cost_history(self) -> list[float]:
        """Cost of the mean entering each iteration (sample 0), then the best sample's."""
        return [it.mean_cost for it in self.iterations] + [float(self.iterations[-1].costs.min())]


class MPPI:
    """Model predictive path integral control over control sequences of a fixed length."""

    def __init__(self, config: MPPIConfig, u_min: float, u_max: float) -> None:
        if config.samples < 2 or config.iterations < 1 or config.temperature <= 0:
            raise ValueError("MPPI needs samples ≥ 2, iterations ≥ 1 and temperature > 0")
        self.config = config
        self.u_min, self.u_max = u_min, u_max
        self.rng = np.random.default_rng(config.seed)

    def iterate(self, mean: np.ndarray, cost_fn: Callable[[np.ndarray], np.ndarray]):
        """One MPPI update of `mean` (T,); cost_fn maps samples (K, T) to costs (K,)."""
        k, t = self.config.samples, len(mean)
        noise = self._noise(k, t)
        noise[0] = 0.0
        samples = np.clip(mean[None, :] + noise, self.u_min, self.u_max)
        costs = np.asarray(cost_fn(samples), float)
        costs = np.where(np.isfinite(costs), costs, np.inf)
        if not np.isfinite(costs.min()):  # every rollout diverged: keep the mean
            return mean.copy(), MPPIIteration(samples, costs, np.eye(k)[0])
        w = np.exp(-(costs - costs.min()) / self.config.temperature)
        w /= w.sum()
        return w @ samples, MPPIIteration(samples, costs, w)

    def _noise(self, k: int, t: int) -> np.ndarray:
        """(k, t) samples of N(0, σ²) per step, moving-average smoothed over `smoothing`."""
        w = self.config.noise_smoothing_steps
        white = self.rng.normal(0.0, 1.0, (k, t + w - 1))
        if w > 1:
            c = np.cumsum(np.pad(white, ((0, 0), (1, 0))), axis=1)
            white = (c[:, w:] - c[:, :-w]) / np.sqrt(w)  # window sum / √w keeps unit variance
        return self.config.noise_std * white

    def optimize(
        self,
        mean: np.ndarray,
        cost_fn: Callable[[np.ndarray], np.ndarray],
        iterations: int | None = None,
    ) -> MPPIResult:
        result = MPPIResult(mean=np.clip(np.asarray(mean, float), self.u_min, self.u_max))
        for _ in range(iterations or self.config.iterations):
            result.mean, it = self.iterate(result.mean, cost_fn)
            result.iterations.append(it)
        return result


def shift(mean: np.ndarray, steps: int, length: int | None = None) -> np.ndarray:
    """Warm start: drop the first `steps` inputs, hold the last one to fill `length`."""
    length = len(mean) - steps if length is None else length
    rest = mean[steps:]
    if len(rest) >= length:
        return rest[:length].copy()
    fill = rest[-1] if len(rest) else (mean[-1] if len(mean) else 0.0)
    return np.concatenate([rest, np.full(length - len(rest), fill)])


def terminal_cost(x_final: np.ndarray, x_target: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """J = (x_f − x_d)ᵀ Q (x_f − x_d) with Q = diag(weights), for (..., 7) final states."""
    e = x_final - x_target
    return (e * e * weights).sum(-1)
