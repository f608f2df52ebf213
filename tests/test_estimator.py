"""State estimation: the constant-acceleration tracker and the servo model."""

import numpy as np
import pytest

from vpm_taichi.estimator import AlphaBetaGamma, ServoModel, StateEstimator


def test_tracker_has_no_lag_under_constant_acceleration():
    f = AlphaBetaGamma(0.5)
    dt = 1 / 120
    for k in range(120):
        t = k * dt
        f.update(t, 7 * t - 5 * t * t)
    assert f.x == pytest.approx(7 * t - 5 * t * t, abs=1e-9)
    assert f.v == pytest.approx(7 - 10 * t, abs=1e-9)
    assert f.a == pytest.approx(-10.0, abs=1e-6)


def test_tracker_rate_noise_is_bounded_for_mocap_noise():
    rng = np.random.default_rng(0)
    f = AlphaBetaGamma(0.5)
    dt, v = 1 / 120, []
    for k in range(1200):
        f.update(k * dt, 3.0 * k * dt + rng.normal(0, 5e-4))
        v.append(f.v)
    # 0.5 mm position noise at 120 Hz: rate noise of a few cm/s, no bias.
    assert abs(np.mean(v[100:]) - 3.0) < 0.01 and np.std(v[100:]) < 0.1


def test_servo_follows_late_and_rate_limited():
    s = ServoModel(rate=10.0, latency=0.03)
    s.command(0.0, 0.5)
    assert s.advance(0.02) == 0.0  # not yet: latency
    s.advance(0.03)
    assert s.advance(0.05) == pytest.approx(0.2)  # 20 ms at 10 rad/s
    assert s.advance(1.0) == pytest.approx(0.5)


def test_estimator_state_layout():
    e = StateEstimator(0.5, 13.0, 0.0)
    e.seed(0.0, (0.0, 0.0, 0.0), np.array([7.0, 0.0, 0.0]))
    for k in range(1, 30):
        t = k / 120
        e.update(t, 7 * t, -0.5 * t, 0.2 * t)
    x = e.state()
    assert x[[0, 1, 2]] == pytest.approx([7 * t, -0.5 * t, 0.2 * t], abs=1e-6)
    assert x[[4, 5, 6]] == pytest.approx([7.0, -0.5, 0.2], abs=1e-6)
    assert x[3] == 0.0


def test_two_poses_arriving_together_after_a_stall_do_not_wreck_the_rate():
    """Poses are stamped on arrival: one held up 8 ms and the next 0.3 ms behind it (a GIL or
    network stall) gave the tracker a 0.3 ms interval, and ~550 m/s of velocity error."""
    period = 1 / 120
    errors = {}
    for floor in (0.0, 0.5 * period):
        f = AlphaBetaGamma(0.5, min_interval=floor)
        arrivals = [k * period for k in range(60)]
        arrivals[40] += 0.008  # late …
        arrivals[41] = arrivals[40] + 0.0003  # … and the next one right behind it
        worst = 0.0
        for k, t in enumerate(arrivals):
            f.update(t, 7.0 * k * period)  # the pose at its capture time
            if k >= 40:
                worst = max(worst, abs(f.v - 7.0))
        errors[floor] = worst
    assert errors[0.0] > 50.0  # the failure this guards against
    # bounded by the stamp error itself: 8 ms of 7 m/s over a half-period interval
    assert errors[0.5 * period] < 8.0
