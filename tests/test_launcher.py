"""Arming on the launcher (`flight._wait_for_launch`) with the hardware mocked at its
interfaces: a backend with `motioncapture`'s interface (waitForNextFrame(), rigidBodies)
moving a glider, and pyserial's loop:// carrying the relay's real PRESSURE and STATUS
frames."""

import threading
import time
from types import SimpleNamespace

import serial

from vpm_taichi import flight
from vpm_taichi.controller import ControllerConfig
from vpm_taichi.estimator import StateEstimator
from vpm_taichi.hardware import (
    CONFIG_TRIES,
    HardwareError,
    MocapClient,
    MocapConfig,
    PressureTrigger,
    RelayConfig,
    RelayLink,
)
from vpm_taichi.protocol import encode_pressure, encode_status

RATE = 120.0


class Launcher:
    """A 120 Hz mocap stream of a glider resting at x = `x_rest`, launched at frame
    `launch_at` with 30 m/s² (None: never), one frame `glitch` displaced by `jump` in x; it
    ends after `frames` frames (the reader then reports the stream lost). Each frame the
    relay sends a pressure reading on `port` (unless `relay_quiet`). The first `carried`
    frames see it far outside the safety box, carried in. Every 12th frame (100 ms) the relay
    sends STATUS (unless `status` is False), saying it took CONFIG once `link` has sent it
    `takes_config` times (the ones before lost on the wire; None: never)."""

    def __init__(
        self,
        port,
        x_rest=0.0,
        launch_at=None,
        glitch=None,
        jump=0.0,
        frames=90,
        carried=0,
        link=None,
        takes_config=1,
        status=True,
    ):
        self.port, self.x_rest, self.launch_at, self.carried = port, x_rest, launch_at, carried
        self.glitch, self.jump, self.frames, self.n = glitch, jump, frames, 0
        self.link, self.takes_config, self.status = link, takes_config, status
        self.relay_quiet = False
        self.rigidBodies = {}
        self.armed_at: list[int] = []  # the frames at which the PC said "armed"

    def waitForNextFrame(self):
        time.sleep(1.0 / RATE)
        self.n += 1
        if self.n > self.frames:
            raise ConnectionError("stream ended")
        x = self.x_rest + (self.jump if self.n == self.glitch else 0.0)
        if self.n <= self.carried:
            x = -50.0
        if self.launch_at is not None and self.n > self.launch_at:
            x += 0.5 * 30.0 * ((self.n - self.launch_at) / RATE) ** 2
        rot = SimpleNamespace(w=1.0, x=0.0, y=0.0, z=0.0)
        self.rigidBodies = {"glider": SimpleNamespace(position=(x, 0.0, 0.0), rotation=rot)}
        if not self.relay_quiet:
            self.port.write(encode_pressure(100.0 + self.n, self.n & 0xFF))
            if self.status and self.n % 12 == 0:
                took = self.takes_config is not None and self.link.configs_sent >= self.takes_config
                self.port.write(encode_status(self.n, 0, True, self.n & 0xFF, configured=took))


def _arm(x_rest=0.0, launch_at=None, glitch=None, jump=0.0, frames=90, quiet_after=None, **kw):
    """(returned value or the HardwareError, the backend) of `_wait_for_launch`, called
    `before` s after the stream started (the PC planning meanwhile)."""
    cfg = ControllerConfig()
    port = serial.serial_for_url("loop://", timeout=0.01)
    link = RelayLink(RelayConfig(port="loop://", ready_timeout_s=1.0), port=port)
    if (firmware := kw.pop("firmware", None)) is not None:
        port.write(f"READY vpm-relay {firmware}\r\n".encode())
        link.open()  # sends CONFIG
    before = kw.pop("before", 0.0)
    backend = Launcher(port, x_rest, launch_at, glitch, jump, frames, link=link, **kw)
    mocap = MocapClient(MocapConfig(system="mock"))
    mocap.attach(backend, timeout=1.0)
    est = StateEstimator(
        cfg.estimator_discount, 13.0, cfg.link_latency_s, 0.0, cfg.mocap_latency_s, 0.5 / RATE
    )
    time.sleep(before)
    if quiet_after is not None:
        threading.Timer(quiet_after, lambda: setattr(backend, "relay_quiet", True)).start()
    try:
        out = flight._wait_for_launch(
            mocap, est, cfg, link, PressureTrigger(), lambda _: backend.armed_at.append(backend.n)
        )
    except HardwareError as err:
        out = err
    mocap.close()
    return out, backend


def test_one_mocap_outlier_on_the_launcher_does_not_start_the_flight():
    """A 5 cm jump for one frame reads as ~4 m/s through the tracker: it armed the flight
    (0.77 s of elevator commands with the glider on the launcher)."""
    out, _ = _arm(glitch=30, jump=0.05)
    assert isinstance(out, HardwareError) and "stream lost" in str(out)  # still waiting


def test_a_launch_starts_the_flight_at_its_first_fast_frame():
    out, backend = _arm(launch_at=40)
    assert not isinstance(out, HardwareError), out
    t0, launch, readings = out
    assert len(launch) == flight.LAUNCH_FRAMES and launch[0][0] == t0
    # ẋ = 30 m/s² · τ passes 3 m/s 12 frames after the launch; the tracker lags a few
    xs = [x for _, x, _, _ in launch]
    assert all(b > a for a, b in zip(xs, xs[1:], strict=False))
    assert 0.5 * 30 * (11 / RATE) ** 2 < xs[0] < 0.5 * 30 * (20 / RATE) ** 2
    # every reading is kept, stamped at the pose it came with, for the flight's log
    assert len(readings) >= 40 and all(p > 100.0 for _, p in readings)
    assert [t for t, _ in readings] == sorted(t for t, _ in readings)


def test_a_glider_outside_the_safety_box_is_refused_before_it_is_launched():
    out, _ = _arm(x_rest=-20.0, launch_at=10)
    assert isinstance(out, HardwareError)
    assert "outside controller.safety_box" in str(out) and "\n" not in str(out)


def test_a_relay_gone_silent_on_the_launcher_is_an_error():
    out, _ = _arm(quiet_after=0.3)
    assert isinstance(out, HardwareError)
    assert "no frame from the relay" in str(out)


def test_poses_queued_while_the_pc_planned_are_dropped():
    """The reader queues up to 64 poses while the PC plans; arming read them first (half a
    second old). Here the glider was still carried in, outside the box, while it planned."""
    out, _ = _arm(launch_at=60, carried=30, before=0.4, frames=130)
    assert not isinstance(out, HardwareError), out


def test_arming_waits_until_the_relay_says_it_took_config():
    """Firmware 3 says in STATUS whether it took CONFIG. The first CONFIG lost on the wire:
    unnoticed, its failsafe would hold 1500 µs and not the trim. The first report (frame 12)
    says not taken, the link sends CONFIG again, the next (frame 24) says taken: armed."""
    out, backend = _arm(launch_at=60, frames=150, firmware="3", takes_config=2)
    assert not isinstance(out, HardwareError), out
    assert backend.link.configs_sent == 2
    assert len(backend.armed_at) == 1 and backend.armed_at[0] >= 24


def test_a_relay_that_never_takes_config_is_refused_before_arming():
    """Each report says not taken: CONFIG again after the first two, refused at the third."""
    out, backend = _arm(launch_at=80, frames=150, firmware="3", takes_config=None)
    assert isinstance(out, HardwareError) and "did not take CONFIG" in str(out)
    assert backend.link.configs_sent == CONFIG_TRIES and backend.armed_at == []


def test_a_relay_that_sends_no_status_is_refused_before_arming():
    """Firmware 3 whose STATUS frames never arrive (its readings do): arming does not wait
    for ever, it is refused once `CONFIG_WAIT_S` passed without a report."""
    out, backend = _arm(launch_at=100, frames=150, firmware="3", status=False)
    assert isinstance(out, HardwareError) and "no STATUS report" in str(out)
    assert backend.armed_at == [] and backend.n < 100  # refused before the launch


def test_firmware_that_cannot_say_it_took_config_arms_at_once():
    """Firmware 2 takes CONFIG but its STATUS cannot say so (the flag reads 0): the flight
    arms and launches though no report ever says it was taken."""
    out, backend = _arm(launch_at=40, firmware="2", takes_config=None)
    assert not isinstance(out, HardwareError), out
    assert len(backend.armed_at) == 1
