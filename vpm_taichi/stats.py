"""Statistics of an experiment as a referee reads it: medians with bootstrap confidence
intervals, and comparisons paired by seed (the same launch, operator and noise draws)."""

from __future__ import annotations

import numpy as np


def median_ci(
    values: np.ndarray, level: float = 0.95, resamples: int = 10_000, seed: int = 0
) -> tuple[float, float, float]:
    """(median, low, high): the percentile bootstrap interval of the median at `level`
    (a fixed resampling seed, so a report is reproducible)."""
    v = np.asarray(values, float)
    if v.size == 0:
        return (float("nan"),) * 3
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
