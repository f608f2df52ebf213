"""MPPI on a problem with a known optimum, and its warm start."""

import numpy as np
import pytest

from vpm_taichi.mppi import MPPI, MPPIConfig, shift, terminal_cost

DT, T = 0.05, 40


def double_integrator_cost(u: np.ndarray) -> np.ndarray:
    """ẍ = u from rest at 0; J = 10 (x_T − 1)² + v_T² (optimum 0: reach 1 m at rest)."""
    v = np.cumsum(u, axis=1) * DT
    x = np.cumsum(v, axis=1) * DT
    return terminal_cost(
        np.stack([x[:, -1], v[:, -1]], -1), np.array([1.0, 0.0]), np.array([10.0, 1.0])
    )


def test_mppi_reaches_the_optimum_of_a_double_integrator():
    cfg = MPPIConfig(samples=256, temperature=0.01, noise_std=0.5, seed=0, noise_smoothing_steps=1)
    mppi = MPPI(cfg, -2.0, 2.0)
    res = mppi.optimize(np.zeros(T), double_integrator_cost, iterations=60)
    history = res.cost_history
    assert history[0] == pytest.approx(10.0)  # at rest, 1 m short
    assert double_integrator_cost(res.mean[None])[0] < 1e-3
    assert history[10] < 0.1 * history[0] and history[-1] < 1e-4 * history[0]
    assert res.mean.min() >= -2.0 and res.mean.max() <= 2.0


def test_samples_respect_the_rate_limits_and_include_the_mean():
    cfg = MPPIConfig(samples=64, temperature=0.5, noise_std=50.0, seed=1, noise_smoothing_steps=1)
    mppi = MPPI(cfg, -13.0, 13.0)
    mean = np.linspace(-20, 20, T)
    _, it = mppi.iterate(mean, double_integrator_cost)
    assert it.samples.min() >= -13.0 and it.samples.max() <= 13.0
    np.testing.assert_array_equal(it.samples[0], np.clip(mean, -13, 13))
    assert it.weights.sum() == pytest.approx(1.0)


def test_warm_start_shifts_and_holds_the_last_input():
    np.testing.assert_array_equal(shift(np.arange(5.0), 2), [2, 3, 4])
    np.testing.assert_array_equal(shift(np.arange(5.0), 2, 5), [2, 3, 4, 4, 4])
    np.testing.assert_array_equal(shift(np.arange(5.0), 7, 2), [4, 4])
