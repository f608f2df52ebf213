"""Statistics of an experiment as a referee reads it: medians with bootstrap confidence
intervals (none from fewer than 6 samples), and comparisons paired by seed (the same launch,
operator and noise draws)."""

from __future__ import annotations

import math

import numpy as np


def min_samples_for_ci(level: float = 0.95) -> int:
    """The fewest samples of which any interval holds the median with probability ≥ `level`
    whatever the distribution: [min, max] of n holds it with 1 − 2^(1−n) (6 at 95%)."""
    return math.ceil(1.0 - math.log2(1.0 - level) - 1e-12)


def median_ci(
    values: np.ndarray, level: float = 0.95, resamples: int = 10_000, seed: int = 0
) -> tuple[float, float, float]:
    """(median, low, high): the percentile bootstrap interval of the median at `level`
    (a fixed resampling seed, so a report is reproducible). With fewer samples than
    `min_samples_for_ci(level)` no interval reaches that level (the bootstrap's would be
    [min, max], 75% at n = 3): low and high are NaN. Callers remove NaN values first."""
    v = np.asarray(values, float)
    if v.size == 0:
        return (float("nan"),) * 3
    if v.size < min_samples_for_ci(level):
        return float(np.median(v)), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    boot = np.median(v[rng.integers(0, v.size, (resamples, v.size))], axis=1)
    a = (1.0 - level) / 2.0
    return float(np.median(v)), float(np.quantile(boot, a)), float(np.quantile(boot, 1.0 - a))


def paired_wins(errors: np.ndarray, baseline: np.ndarray) -> tuple[int, int]:
    """(k, n): on how many of n seeds `errors` is lower than `baseline` (same seeds, in
    order); ties count as not better."""
    e, b = np.asarray(errors, float), np.asarray(baseline, float)
    if e.shape != b.shape:
        raise ValueError(f"paired comparison needs the same seeds: {e.shape} vs {b.shape}")
    return int(np.sum(e < b)), int(e.size)


def paired_difference_ci(
    errors: np.ndarray, baseline: np.ndarray, level: float = 0.95, resamples: int = 10_000
) -> tuple[float, float, float]:
    """The median of the per-seed differences errors − baseline, with its bootstrap CI."""
    return median_ci(np.asarray(errors, float) - np.asarray(baseline, float), level, resamples)
