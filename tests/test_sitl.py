"""The simulated world: its servo, its mocap before launch and its random draws."""

import os
from dataclasses import replace

import numpy as np
import pytest

from vpm_taichi.glider import THETA, THETADOT, XDOT, ZDOT, X, Z
from vpm_taichi.hardware import ElevatorCalibration
from vpm_taichi.missions import load_mission
from vpm_taichi.protocol import encode_channels
from vpm_taichi.sitl import FAILSAFE_S, SimRelay, SimWorld

RATE = 13.0  # servo rate limit [rad/s]
LIMITS = (-0.9473, 0.4463)  # elevator range [rad]


def _relay_with(frames: list[tuple[float, int]], latency: float = 0.0) -> SimRelay:
    """A simulated relay that received CHANNELS frames (time written, elevator µs on
    channel 2) as protocol bytes through its pty."""
    relay = SimRelay(ElevatorCalibration(), latency, 2)
    for seq, (t, us) in enumerate(frames):
        os.write(relay.slave, encode_channels([1500, us, 1500, 1500, 1500, 1500, 1500, 1500], seq))
        relay.pump(t, expect=seq + 1, timeout=1.0)
    return relay


def test_the_servo_follows_a_frame_that_acts_within_a_truth_step():
    """A frame acting 7.5 ms before the end of a 10 ms step moves the elevator for those
    7.5 ms at the rate limit (read only at the step's start it would not move at all)."""
    cal = ElevatorCalibration()
    relay = _relay_with([(0.0, 1500), (0.0025, 1700)], latency=0.01)  # act at 0.01, 0.0125
    neutral = cal.angle(1500)
    goal = cal.angle(1700)
    assert LIMITS[0] < goal < LIMITS[1]
    assert abs(goal - neutral) > RATE * 0.0075  # the servo cannot get there in the step
    phi = relay.servo(neutral, 0.01, 0.02, RATE, LIMITS)
    assert phi - neutral == pytest.approx(np.sign(goal - neutral) * RATE * 0.0075, rel=1e-12)
    # reached and held until the failsafe, 100 ms after the last frame acted
    assert relay.servo(neutral, 0.01, 0.1, RATE, LIMITS) == pytest.approx(goal, abs=1e-15)
    assert relay.servo(neutral, 0.01, 0.2, RATE, LIMITS) == pytest.approx(neutral, abs=1e-15)
    relay.close()


def test_the_servo_returns_to_neutral_when_the_failsafe_acts_within_a_step():
    cal = ElevatorCalibration()
    relay = _relay_with([(0.0, 1700)])
    held = cal.angle(1700)
    t_fs = FAILSAFE_S
    phi = relay.servo(held, t_fs - 0.002, t_fs + 0.003, RATE, LIMITS)  # 3 ms of it in the step
    assert phi - held == pytest.approx(np.sign(cal.angle(1500) - held) * RATE * 0.003, rel=1e-9)
    relay.close()


def _quiet(m):
    """The mission's world with no launch variation and no mocap noise."""
    s = m.world_setup()
    cfg = replace(s.config, launch_std=(0.0,) * 7, mocap_noise_m=0.0, mocap_noise_rad=0.0)
    return replace(s, config=cfg)


def test_mocap_before_launch_sees_the_glider_on_the_launchers_rail():
    """The first frames report the pose `latency` ago, when the glider was still moving along
    the launcher at its launch velocity (it used to report the launch pose itself, so the
    estimate started a latency's travel, 56 mm, ahead)."""
    m = load_mission("perch.yaml")
    setup = _quiet(m)
    world = SimWorld(setup, np.random.default_rng(0), disturbed=False)
    x0 = np.asarray(setup.launch_state, float)
    lat = setup.config.mocap_latency_s
    assert lat > 0 and x0[XDOT] > 1.0
    x, z, th = world.mocap(0.0)
    want = x0[[X, Z, THETA]] - lat * x0[[XDOT, ZDOT, THETADOT]]
    assert (x, z, th) == pytest.approx(tuple(want), abs=1e-12)
    world.close()


def test_conditions_on_a_seed_share_their_launch_mocap_and_pressure_draws():
    """Paired conditions: the undisturbed flight draws no firing time, and that must not shift
    its other draws against the disturbed flights' on the same seed."""
    m = load_mission("perch_disturbed.yaml")
    setup = m.world_setup()
    worlds = [SimWorld(setup, np.random.default_rng(7), disturbed=d) for d in (False, True)]
    quiet, ringed = worlds
    assert ringed.ring is not None and quiet.ring is None
    assert np.array_equal(quiet.x0, ringed.x0)
    noise = [[w.mocap(0.0) for _ in range(5)] for w in worlds]
    assert noise[0] == noise[1]
    before = [w.prelaunch_pressures() for w in worlds]
    t_fire = ringed.ring.t_fire
    early = [i for i, (t, _) in enumerate(before[0]) if t < t_fire]
    assert len(early) > 10
    assert [before[0][i] for i in early] == [before[1][i] for i in early]
    for w in worlds:
        w.close()


def test_the_servo_stops_at_the_elevator_limit():
    """A pulse past the range (µs rounding puts the limit's pulse ~1 mrad beyond it) moves
    the servo only to the limit."""
    cal = ElevatorCalibration()
    over = cal.pulse(1.2 * LIMITS[1])
    relay = _relay_with([(0.0, over)])
    assert cal.angle(over) > LIMITS[1]
    end = relay.servo(cal.angle(1500), 0.0, 0.09, RATE, LIMITS)
    assert end == LIMITS[1]
    relay.close()


def test_a_frame_acting_within_a_step_already_taken_is_not_lost():
    """With a link faster than a truth step (the ideal world: no latency, 10 ms truth), the
    step that covers a pose is taken before the frame sent on it arrives; it is taken again
    with the frame, so the elevator moves from the moment the frame acts."""
    m = load_mission("perch.yaml")
    s = _quiet(m)
    setup = replace(s, config=replace(s.config, link_latency_s=0.0, truth_dt=0.01))
    world = SimWorld(setup, np.random.default_rng(0), disturbed=False)
    cal = setup.calibration
    phi0 = float(world.x0[3])
    world.advance(0.004)  # takes the step [0, 10 ms]
    up = cal.pulse(phi0 + 0.3)
    os.write(world.relay.slave, encode_channels([1500, up, 1500, 1500, 1500, 1500, 1500, 1500], 0))
    world.relay.pump(0.004, expect=1, timeout=1.0)  # acts at 4 ms, within that step
    world.advance(0.012)
    phi = world.truth_at(0.01)[3]
    assert phi - phi0 == pytest.approx(RATE * 0.006, rel=1e-9)
    world.close()
