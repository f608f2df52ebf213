"""The hardware chain with real protocol bytes: pyserial loop://, a pty with a fake relay,
and the motioncapture mock backend."""

import math
import os
import select
import threading
import time

import numpy as np
import pytest
import serial

from vpm_taichi.hardware import (
    ElevatorCalibration,
    HardwareError,
    MocapClient,
    MocapConfig,
    PressureTrigger,
    RelayConfig,
    RelayLink,
)
from vpm_taichi.protocol import CHANNELS, CONFIG, FrameDecoder, encode_pressure


def test_loop_round_trip_of_elevator_commands():
    port = serial.serial_for_url("loop://", timeout=0.05)
    port.write(b"boot noise\nREADY vpm-relay 2\n")
    link = RelayLink(RelayConfig(port="loop://", ready_timeout_s=1.0), port=port)
    link.open()
    us = link.send_elevator(-0.3)
    frames = link.poll()  # loop:// hands our own bytes back
    assert [f.kind for f in frames] == [CONFIG, CHANNELS]  # the relay configured first
    pulses = frames[1].channels()
    assert len(pulses) == 8 and pulses[1] == us and pulses[0] == 1500
    assert us == ElevatorCalibration().pulse(-0.3) < 1500


def test_calibration_is_linear_clamped_and_reversible():
    cal = ElevatorCalibration(neutral_us=1520, us_per_rad=400, reverse=True)
    assert cal.pulse(0.0) == 1520 and cal.pulse(0.5) == 1320
    assert cal.pulse(10.0) == 1000 and cal.pulse(-10.0) == 2000
    assert cal.angle(cal.pulse(0.25)) == pytest.approx(0.25)


class FakeRelay(threading.Thread):
    """A relay on the master side of a pty: READY, then decodes frames, sends pressure."""

    def __init__(self, pressures=(1.0, 2.0, 40.0), reads=True):
        super().__init__(daemon=True)
        self.reads = reads  # False: a wedged relay that never takes the bytes
        self.master, slave = os.openpty()
        self.path = os.ttyname(slave)
        os.close(slave)
        self.pressures = pressures
        self.decoder = FrameDecoder()
        self.frames = []
        self.configs = []
        self.stop = threading.Event()

    def run(self):
        try:
            time.sleep(0.3)  # a Nano boots after the DTR reset; pyserial flushed its input
            os.write(self.master, b"READY vpm-relay 2\r\n")
            for i, p in enumerate(self.pressures):
                os.write(self.master, encode_pressure(p, i))
            while not self.stop.is_set():
                if not self.reads:
                    self.stop.wait(0.02)
                    continue
                r, _, _ = select.select([self.master], [], [], 0.02)
                if r:  # CHANNELS frames; the link's CONFIG after READY is not one
                    got = self.decoder.feed(os.read(self.master, 1024))
                    self.frames += [f for f in got if f.kind == CHANNELS]
                    self.configs += [f for f in got if f.kind == CONFIG]
        except OSError:
            pass

    def unplug(self):
        self.stop.set()
        time.sleep(0.05)
        os.close(self.master)


def test_pty_round_trip_with_a_fake_relay():
    dev = FakeRelay()
    dev.start()
    link = RelayLink(RelayConfig(port=dev.path, ready_timeout_s=2.0))
    link.open()
    for phi in (0.1, -0.2, 0.3):
        link.send_elevator(phi)
    deadline = time.monotonic() + 2.0
    pressures = []
    while time.monotonic() < deadline and (len(dev.frames) < 3 or len(pressures) < 3):
        pressures += link.pressures()
        time.sleep(0.01)
    cal = ElevatorCalibration()
    assert [f.channels()[1] for f in dev.frames[:3]] == [cal.pulse(p) for p in (0.1, -0.2, 0.3)]
    assert pressures == [1.0, 2.0, 40.0]
    link.close()
    time.sleep(0.05)
    assert dev.frames[-1].channels() == [1500] * 8  # neutral on close
    dev.unplug()


def test_unplugged_port_is_a_one_line_error_and_close_still_works():
    dev = FakeRelay(pressures=())
    dev.start()
    link = RelayLink(RelayConfig(port=dev.path, ready_timeout_s=2.0))
    link.open()
    link.send_elevator(0.0)
    dev.unplug()
    with pytest.raises(HardwareError, match="lost") as err:
        for _ in range(50):
            link.send_elevator(0.1)
            link.poll()
            time.sleep(0.005)
    assert "\n" not in str(err.value)
    link.close()  # best effort neutral, no exception


def test_a_write_descheduled_past_its_timeout_is_not_a_lost_link(monkeypatch):
    """pyserial times the whole write call: a process descheduled for longer than the write
    timeout (a loaded machine) raised 'Write timeout' after its bytes had gone out, and the
    flight aborted as if the link were wedged (one flight in 80 of a campaign on 2 cores)."""
    import serial.serialposix as posix

    dev = FakeRelay(pressures=())
    dev.start()
    link = RelayLink(RelayConfig(port=dev.path, ready_timeout_s=2.0))
    link.open()
    real_write, fd = os.write, link.port.fileno()
    stalls = []

    def write_then_stall(f, data):  # the OS took the bytes, then ran something else
        n = real_write(f, data)
        if f == fd and not stalls:
            stalls.append(n)
            time.sleep(2 * link.config.write_timeout_s)
        return n

    monkeypatch.setattr(posix.os, "write", write_then_stall)
    link.send_elevator(0.2)  # no HardwareError
    monkeypatch.undo()
    link.send_elevator(-0.1)
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and len(dev.frames) < 3:
        time.sleep(0.01)
    cal = ElevatorCalibration()
    assert stalls and [f.channels()[1] for f in dev.frames[:3]] == [
        cal.pulse(0.2),
        cal.pulse(0.2),  # sent again: harmless, the same frame
        cal.pulse(-0.1),
    ]
    link.close()
    dev.unplug()


def test_a_wedged_link_ends_the_flight_in_one_line_instead_of_hanging():
    """The relay stops taking bytes (a stalled USB adapter): once the pty's buffer is full a
    write would block for ever; it must become HardwareError within the write timeout, and
    close() (neutral first) must return, reporting that neutral was not sent."""
    dev = FakeRelay(pressures=(), reads=False)
    dev.start()
    link = RelayLink(RelayConfig(port=dev.path, ready_timeout_s=2.0))
    link.open()
    box = {}

    def fly():
        try:
            for _ in range(1_000_000):  # the buffer holds ~1 000 frames
                link.send_elevator(0.1)
        except HardwareError as err:
            box["err"] = err
        box["closed"] = link.close()

    th = threading.Thread(target=fly, daemon=True)
    th.start()
    th.join(20.0)
    assert not th.is_alive(), "a write to the wedged link never returned"
    assert "lost" in str(box["err"]) and "\n" not in str(box["err"])
    assert link.sent > 100 and box["closed"] is False
    dev.unplug()


def test_missing_port_and_silent_relay():
    with pytest.raises(HardwareError, match="/dev/ttyNOPE: cannot open"):
        RelayLink(RelayConfig(port="/dev/ttyNOPE")).open()
    port = serial.serial_for_url("loop://", timeout=0.01)
    with pytest.raises(HardwareError, match="no READY line"):
        RelayLink(RelayConfig(port="loop://", ready_timeout_s=0.2), port=port).open()


def test_pressure_trigger_fires_once_above_the_running_baseline():
    trig = PressureTrigger(threshold=15.0, tau=0.5)
    t = np.arange(0, 3, 0.01)
    drift = 100.0 + 3.0 * t  # slow drift must not fire
    p = drift + np.where((t > 2.0) & (t < 2.1), 20.0, 0.0)
    fired = [ti for ti, pi in zip(t, p, strict=True) if trig.update(ti, pi)]
    assert fired == [pytest.approx(2.01, abs=0.011)]


def test_pressure_trigger_is_armed_at_launch_by_readings_before_it():
    """Readings on the launcher build the baseline, so the first reading in flight over the
    threshold fires; a trigger started at launch is blind for its 10-reading warm-up."""
    armed, cold = PressureTrigger(15.0, 1.0), PressureTrigger(15.0, 1.0)
    assert not any(armed.update(-1.0 + 0.01 * i, 100.0) for i in range(100))
    assert armed.baseline == pytest.approx(100.0)
    flight = [(0.01 * k, 100.0 + (20.0 if k >= 2 else 0.0)) for k in range(12)]
    assert [t for t, p in flight if armed.update(t, p)] == [pytest.approx(0.02)]
    assert [t for t, p in flight if cold.update(t, p)] == [pytest.approx(0.10)]


def test_pressure_readings_that_arrive_together_each_count_one_relay_period():
    """A burst read at one stamp (the serial buffer's backlog) moves the baseline as the same
    readings 10 ms apart would; with no step it stayed at the oldest reading, and a slow
    drift of 3 Pa/s then fired the trigger on the launcher."""
    drift = [100.0 + 0.03 * i for i in range(600)]  # 6 s at 100 Hz
    burst, spaced = PressureTrigger(15.0, 1.0), PressureTrigger(15.0, 1.0)
    assert not any(burst.update(5.0, p) for p in drift)
    assert not any(spaced.update(0.01 * i, p) for i, p in enumerate(drift))
    assert burst.baseline == pytest.approx(spaced.baseline, abs=1e-9)
    assert burst.baseline > 110.0  # it followed the drift (from 100 to 118 Pa)


def test_discard_input_drops_readings_queued_before_arming():
    dev = FakeRelay(pressures=(7.0,) * 50)
    dev.start()
    link = RelayLink(RelayConfig(port=dev.path, ready_timeout_s=2.0))
    link.open()
    time.sleep(0.2)  # the 50 readings wait in the port's input
    link.discard_input()
    os.write(dev.master, encode_pressure(42.0, 0))
    deadline, got = time.monotonic() + 2.0, []
    while not got and time.monotonic() < deadline:
        got = link.pressures()
    assert got == [42.0]
    link.close()
    dev.unplug()


def test_a_relay_that_restarts_mid_session_is_configured_again_and_ends_the_flight():
    """A Nano that browns out boots with its own failsafe (1500 µs, [1000, 2000]) and says
    READY again: unnoticed, the hold after the flight went to 1500 µs instead of the trim."""
    dev = FakeRelay(pressures=(1.0,))
    dev.start()
    cal = ElevatorCalibration(neutral_us=1560)
    link = RelayLink(RelayConfig(port=dev.path, ready_timeout_s=2.0, calibration=cal))
    link.open()
    deadline = time.monotonic() + 2.0
    while not dev.configs and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(dev.configs) == 1
    assert link.pressures(wait_for=1, timeout=1.0) == [1.0]  # frames alone are no restart
    os.write(dev.master, b"READY vpm-re")  # the line split across two reads
    link.poll()
    os.write(dev.master, b"lay 2\r\n")
    with pytest.raises(HardwareError, match="relay restarted"):
        link.poll(wait_for=1, timeout=1.0)
    deadline = time.monotonic() + 2.0
    while len(dev.configs) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(dev.configs) == 2 and dev.configs[1].payload == dev.configs[0].payload
    link.close()
    dev.unplug()


def test_silent_for_counts_from_the_relays_last_frame():
    dev = FakeRelay(pressures=())
    dev.start()
    link = RelayLink(RelayConfig(port=dev.path, ready_timeout_s=2.0))
    link.open()
    time.sleep(0.25)
    link.poll()
    assert link.silent_for() > 0.2  # nothing since READY
    os.write(dev.master, encode_pressure(3.0, 0))
    assert link.pressures(wait_for=1, timeout=1.0) == [3.0]
    assert link.silent_for() < 0.1
    link.discard_input()  # arming: what came before no longer counts against it
    assert link.silent_for() < 0.1
    link.close()
    dev.unplug()


def test_mocap_mock_backend_pose_and_axis_mapping():
    half = math.radians(30) / 2  # 30° nose-up about the mocap's -y (x forward, z up)
    body = f"glider(1.5,0.2,-0.4,{math.cos(half)},0,{-math.sin(half)},0)"
    client = MocapClient(
        MocapConfig(system="mock", extra=(("rigid_bodies", body), ("frequency", "120")))
    )
    client.connect()
    pose = client.next_pose()
    assert (pose.x, pose.z) == pytest.approx((1.5, -0.4))
    assert pose.theta == pytest.approx(math.radians(30))
    assert client.next_pose().t > pose.t  # streaming at 120 Hz
    time.sleep(0.1)  # a control loop that fell behind: ~12 frames wait in the queue
    got = client.next_poses()
    assert len(got) >= 4 and all(b.t > a.t for a, b in zip(got, got[1:], strict=False))
    newest = got[-1].t
    assert client.next_poses()[0].t > newest  # the queue was emptied: the next one is new
    assert client.close()
    mapped = MocapClient(MocapConfig(forward_axis="-y", up_axis="+x"))
    x, z, th = mapped.pose(np.array([1.0, -2.0, 3.0]), (1.0, 0.0, 0.0, 0.0))
    assert (x, z) == (2.0, 1.0) and th == pytest.approx(math.atan2(1.0, 0.0))


VICON_CONNECT = """
import os, socket, sys, time
from vpm_taichi.hardware import HardwareError, MocapClient, MocapConfig
server, timeout = sys.argv[1], float(sys.argv[2])
srv = socket.socket(); srv.bind(("127.0.0.1", 0)); port = srv.getsockname()[1]
if server == "silent":
    srv.listen(1)  # accepts, never speaks
else:
    srv.close()  # nothing listens: Vicon's SDK retries for ever holding the GIL
t0 = time.monotonic()
try:
    cfg = MocapConfig(system="vicon", host=f"127.0.0.1:{port}", connect_timeout_s=timeout)
    MocapClient(cfg).connect()
    print("connected?")
except HardwareError as err:
    print(err, round(time.monotonic() - t0, 2))
sys.stdout.flush()
os._exit(0)  # the SDK's reader thread may still be blocked in C++
"""


def _vicon_connect(server: str, timeout: float) -> tuple[str, float]:
    """(the one-line error, seconds it took) of a Vicon connect to a local server that is
    `silent` (accepts, never speaks) or `refused` (nothing listens), in a child process."""
    import subprocess
    import sys

    args = [sys.executable, "-c", VICON_CONNECT, server, str(timeout)]
    out = subprocess.run(args, capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    msg, took = out.stdout.strip().rsplit(" ", 1)
    assert msg.startswith("mocap vicon at 127.0.0.1:")
    return msg, float(took)


def test_mocap_connect_times_out_on_a_silent_server():
    msg, took = _vicon_connect("silent", 0.5)
    assert "no frame at all" in msg and 0.4 < took < 2.0


def test_a_server_that_streams_without_our_body_says_so():
    """The `motioncapture` mock streams frames with no rigid body: the message is about the
    body's name, not the server (both read "no frame of rigid body 'glider'")."""
    from vpm_taichi.hardware import HardwareError, MocapClient, MocapConfig

    c = MocapClient(MocapConfig(system="mock", rigid_body="glider", connect_timeout_s=0.5))
    with pytest.raises(HardwareError, match=r"frames, but no rigid body 'glider' in them"):
        c.connect()
    c.close()


def test_mocap_connect_to_a_refused_port_times_out_in_one_line():
    """The Vicon backend on a port nobody listens on (its software not running) never
    returns and holds the GIL, so a thread's timeout cannot end it; the connect is probed in
    a child process that is killed at the timeout."""
    msg, took = _vicon_connect("refused", 1.0)
    assert "no answer within 1.0 s" in msg and 0.9 < took < 3.0
