"""The hardware chain: motion capture in, the serial relay out (PPM to the transmitter's trainer
port), and the pressure sensor that detects the vortex ring.

Every failure a user can cause or meet on the bench raises `HardwareError` with a one-line
message: no such serial port, no READY line, a port unplugged mid-flight, a mocap server that
does not answer within the connect timeout, a rigid body that is not streamed.
"""

from __future__ import annotations

import json
import math
import queue
import select
import subprocess
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np
import serial

from .protocol import (
    PRESSURE,
    READY_PREFIX,
    STATUS,
    Frame,
    FrameDecoder,
    ProtocolError,
    Status,
    encode_channels,
    encode_config,
)


class HardwareError(RuntimeError):
    """A hardware problem; str() is the one-line message for the user."""


#: The relay's STATUS reports (one per 100 ms) that may say CONFIG was not taken before
#: arming is refused (CONFIG is sent again after each but the last), and how long arming
#: waits for a report that says it was taken.
CONFIG_TRIES = 3
CONFIG_WAIT_S = 0.5


@dataclass(frozen=True)
class ElevatorCalibration:
    """Pulse width for an elevator angle: µs = neutral + sign · φ · us_per_rad, clamped."""

    neutral_us: int = 1500
    us_per_rad: float = 527.8  # ≈ 500 µs / 0.9473 rad: full down at φ_min
    reverse: bool = False
    min_us: int = 1000
    max_us: int = 2000

    def unclamped(self, phi: float) -> float:
        """The pulse width [µs] for φ before the [min_us, max_us] clamp."""
        sign = -1.0 if self.reverse else 1.0
        return self.neutral_us + sign * phi * self.us_per_rad

    def pulse(self, phi: float) -> int:
        return int(round(min(max(self.unclamped(phi), self.min_us), self.max_us)))

    def angle(self, pulse_us: int) -> float:
        sign = -1.0 if self.reverse else 1.0
        return sign * (pulse_us - self.neutral_us) / self.us_per_rad


@dataclass(frozen=True)
class RelayConfig:
    port: str = "/dev/ttyUSB0"  # a device path or any pyserial URL (loop://, a pty path)
    baud: int = 115200
    channels: int = 8
    elevator_channel: int = 2  # 1-based; 2 on Futaba radios
    ready_timeout_s: float = 3.0  # opening the port resets the Nano (DTR)
    # A frame is ~2 ms of bytes at 115200 baud: a write blocked this long means the link is
    # wedged (a stalled USB adapter), and the flight must end instead of hanging in it.
    write_timeout_s: float = 0.05
    calibration: ElevatorCalibration = ElevatorCalibration()


class RelayLink:
    """The PC side of the relay: CHANNELS frames out, PRESSURE/STATUS frames in."""

    def __init__(self, config: RelayConfig, port: serial.SerialBase | None = None) -> None:
        self.config = config
        self.port = port
        self.decoder = FrameDecoder()
        self.seq = 0
        self.sent = 0
        self.malformed = 0  # CRC-valid frames whose payload does not fit their type
        self._pending: list[Frame] = []
        self._reports: list[Status] = []  # STATUS frames not yet taken
        self._heard = time.monotonic()  # when the relay last sent a frame
        self.firmware: str | None = None  # the version its READY line gave
        self.configs_sent = 0
        self._config_refusals = 0  # STATUS reports that said CONFIG was not taken
        self._config_wait_from: float | None = None

    def open(self) -> None:
        """Open the port and wait for the relay's READY line."""
        cfg = self.config
        if self.port is None:
            try:
                self.port = serial.serial_for_url(
                    cfg.port, baudrate=cfg.baud, timeout=0.05, write_timeout=cfg.write_timeout_s
                )
            except (serial.SerialException, ValueError, OSError) as err:
                raise HardwareError(f"serial port {cfg.port}: cannot open ({_why(err)})") from None
        else:
            self.port.write_timeout = cfg.write_timeout_s
        deadline = time.monotonic() + cfg.ready_timeout_s
        pending = b""
        while time.monotonic() < deadline:
            pending += self._read(256)
            if READY_PREFIX in pending:
                rest = pending[pending.index(READY_PREFIX) :]
                if b"\n" in rest:
                    end = rest.index(b"\n")
                    self._check_version(
                        rest[len(READY_PREFIX) : end].strip().decode(errors="replace")
                    )
                    self._pending = self.decoder.feed(rest[end + 1 :])
                    self._configure()
                    self._heard = time.monotonic()
                    return
            time.sleep(0.005)
        raise HardwareError(
            f"serial port {cfg.port}: no READY line from the relay within {cfg.ready_timeout_s} s"
        )

    def _check_version(self, version: str) -> None:
        """Firmware 1 ignores CONFIG: its failsafe holds 1500 µs and clamps to [1000, 2000],
        which only a calibration with those values can fly with."""
        self.firmware = version
        cal = self.config.calibration
        if version == "1" and (cal.neutral_us, cal.min_us, cal.max_us) != (1500, 1000, 2000):
            raise HardwareError(
                f"serial port {self.config.port}: the relay runs firmware vpm-relay 1, whose "
                f"failsafe holds 1500 µs, not neutral_us {cal.neutral_us}: flash firmware/relay"
            )

    def _configure(self) -> None:
        """The relay's failsafe neutral and clamp from the calibration (its own defaults are
        1500 µs and [1000, 2000]: a trimmed elevator would go to 1500 on failsafe)."""
        cal = self.config.calibration
        self._write(encode_config(cal.neutral_us, cal.min_us, cal.max_us, self.seq))
        self.seq = (self.seq + 1) & 0xFF
        self.configs_sent += 1

    @property
    def confirms_config(self) -> bool:
        """Whether the relay's STATUS says when it took CONFIG (firmware 3 on)."""
        try:
            return int(self.firmware or "") >= 3
        except ValueError:
            return False

    def config_confirmed(self, reports: list[Status]) -> bool:
        """Whether the relay has said it took CONFIG, from the STATUS `reports` since the last
        call (True for firmware that cannot say). A CONFIG lost on the wire would leave the
        failsafe at 1500 µs and the clamp at [1000, 2000]: reports that say it was not taken
        send it again, and `CONFIG_TRIES` of them, or none that says so within
        `CONFIG_WAIT_S` of the first call, are a HardwareError."""
        if not self.confirms_config or any(r.configured for r in reports):
            return True
        now = time.monotonic()
        if self._config_wait_from is None:
            self._config_wait_from = now
        self._config_refusals += len(reports)
        port = self.config.port
        if self._config_refusals >= CONFIG_TRIES:
            raise HardwareError(
                f"serial port {port}: the relay did not take CONFIG (sent {self.configs_sent} "
                f"times): its failsafe would hold 1500 µs, not neutral_us "
                f"{self.config.calibration.neutral_us}"
            )
        if now - self._config_wait_from > CONFIG_WAIT_S:
            raise HardwareError(
                f"serial port {port}: no STATUS report from the relay in {CONFIG_WAIT_S:g} s to "
                "say it took CONFIG (it sends one every 100 ms)"
            )
        if reports:
            self._configure()
        return False

    def _write(self, data: bytes) -> None:
        for attempt in range(2):
            try:
                self.port.write(data)
                return
            except serial.SerialTimeoutException as err:
                # pyserial times the whole call, so a process descheduled past the timeout
                # (a loaded machine) read as wedged although its bytes had gone out (one
                # flight in 80 of a campaign). Wedged is no room for more: otherwise send
                # the frame again (a repeated or cut frame is harmless, the relay rescans).
                if attempt == 1 or not self._has_room():
                    raise HardwareError(
                        f"serial port {self.config.port}: lost ({_why(err)})"
                    ) from None
            except (serial.SerialException, OSError) as err:
                raise HardwareError(f"serial port {self.config.port}: lost ({_why(err)})") from None

    def _has_room(self) -> bool:
        """Whether the port takes bytes now (False where it cannot tell: a URL handler)."""
        try:
            return bool(select.select([], [self.port.fileno()], [], 0)[1])
        except (AttributeError, NotImplementedError, OSError, ValueError, TypeError):
            return False

    def send_pulses(self, pulses: list[int]) -> None:
        data = encode_channels(pulses, self.seq)
        self.seq = (self.seq + 1) & 0xFF
        self._write(data)
        self.sent += 1

    def send_elevator(self, phi: float) -> int:
        """Command elevator angle φ [rad]; the other channels stay neutral. Returns the µs."""
        pulses = [self.config.calibration.neutral_us] * self.config.channels
        us = self.config.calibration.pulse(phi)
        pulses[self.config.elevator_channel - 1] = us
        self.send_pulses(pulses)
        return us

    def poll(self, wait_for: int = 0, timeout: float = 0.05) -> list[Frame]:
        """Frames received since the last poll; waits up to `timeout` for `wait_for` frames
        (lock-step simulation: a pty hands bytes over asynchronously)."""
        frames, self._pending = self._pending, []
        deadline = time.monotonic() + timeout
        while True:
            data = self._read(4096)
            if data:
                got = self.decoder.feed(data)
                self._check_restart()
                if got:
                    self._heard = time.monotonic()
                frames += got
            if len(frames) >= wait_for or time.monotonic() > deadline:
                return frames
            time.sleep(0.0002)

    def _check_restart(self) -> None:
        """A READY line after `open` is the relay booting again (a brown-out, a USB reset):
        its failsafe is back at 1500 µs and [1000, 2000]. CONFIG goes again (the hold after
        `close` is then the trim), and the flight ends: the servo was in failsafe meanwhile."""
        if self.decoder.ready_lines:
            try:
                self._configure()
            except HardwareError:
                pass
            raise HardwareError(f"serial port {self.config.port}: the relay restarted (READY)")

    def silent_for(self) -> float:
        """Seconds since the relay last sent a frame (it sends a reading every 10 ms)."""
        return time.monotonic() - self._heard

    def pressures(self, wait_for: int = 0, timeout: float = 0.05) -> list[float]:
        """Pressure readings [Pa] received since the last poll, waiting up to `timeout` for
        `wait_for` of them (STATUS frames are kept for `take_reports` and do not count). A
        PRESSURE or STATUS frame of the wrong length is dropped and counted in `malformed`
        (a flight never stops for one)."""
        out: list[float] = []
        deadline = time.monotonic() + timeout
        while True:
            for f in self.poll():
                try:
                    if f.kind == PRESSURE:
                        out.append(f.pressure())
                    elif f.kind == STATUS:
                        self._reports.append(f.status())
                except ProtocolError:
                    self.malformed += 1
            if len(out) >= wait_for or time.monotonic() > deadline:
                return out
            time.sleep(0.0002)

    def take_reports(self) -> list[Status]:
        """The relay's STATUS reports that arrived with the readings since the last call; the
        relay sends one every 100 ms."""
        reports, self._reports = self._reports, []
        return reports

    def discard_input(self) -> None:
        """Drop what the relay sent so far (readings queued while the PC planned: stamped
        all at once, they would set the trigger's baseline to a stale value)."""
        self._pending = []
        self._reports = []
        self.decoder = FrameDecoder()
        self._heard = time.monotonic()
        try:
            self.port.reset_input_buffer()
        except (serial.SerialException, OSError) as err:
            raise HardwareError(f"serial port {self.config.port}: lost ({_why(err)})") from None

    def close(self) -> bool:
        """Neutral first (best effort: a lost port cannot take it), then close. True when
        the neutral frame was written (a frame cut by an interrupt before it is harmless: the
        relay rescans and finds the neutral frame after it)."""
        if self.port is None:
            return False
        sent = False
        try:
            self.send_pulses([self.config.calibration.neutral_us] * self.config.channels)
            sent = True
            self._drain(10 * self.config.write_timeout_s)  # before closing; bounded
        except (HardwareError, serial.SerialException, OSError):
            pass
        try:
            self.port.close()
        except (serial.SerialException, OSError):
            pass
        self.port = None
        return sent

    def _drain(self, timeout: float) -> None:
        """Wait up to `timeout` for the output to leave (not `flush`: tcdrain has no timeout,
        and a wedged adapter would hold the exit forever; loop:// holds its bytes until read)."""
        deadline = time.monotonic() + timeout
        try:
            while self.port.out_waiting and time.monotonic() < deadline:
                time.sleep(0.001)
        except (AttributeError, NotImplementedError):  # a URL handler without out_waiting
            pass

    def _read(self, n: int) -> bytes:
        try:
            waiting = self.port.in_waiting
            return self.port.read(min(max(waiting, 1), n)) if waiting else b""
        except (serial.SerialException, OSError) as err:
            raise HardwareError(f"serial port {self.config.port}: lost ({_why(err)})") from None


#: The relay reports a pressure reading every 10 ms (firmware/relay/relay.ino `loop`).
PRESSURE_PERIOD_S = 0.01


class PressureTrigger:
    """Fires once when the pressure rises `threshold` [Pa] over a running baseline.

    The baseline is an exponential average with time constant `tau` [s], frozen once fired.
    Readings that arrive together (one stamp) each count as one relay period.
    """

    def __init__(
        self,
        threshold: float = 15.0,
        tau: float = 1.0,
        warmup: int = 10,
        period: float = PRESSURE_PERIOD_S,
    ) -> None:
        self.threshold, self.tau, self.warmup, self.period = threshold, tau, warmup, period
        self.baseline: float | None = None
        self.count = 0
        self.fired_at: float | None = None
        self._last_t: float | None = None

    def update(self, t: float, pascal: float) -> bool:
        """Feed a reading at time t [s]; True on the reading that fires."""
        if self.fired_at is not None:
            return False
        if self.baseline is None:
            self.baseline, self._last_t = pascal, t
        self.count += 1
        if self.count > self.warmup and pascal - self.baseline > self.threshold:
            self.fired_at = t
            return True
        dt = t - self._last_t
        a = 1.0 - math.exp(-(dt if dt > 0.0 else self.period) / self.tau)
        self.baseline += a * (pascal - self.baseline)
        self._last_t = t
        return False

    def shift_clock(self, dt: float) -> None:
        """Move its stamps by dt [s] (to the flight's clock, t = 0 at launch)."""
        if self._last_t is not None:
            self._last_t += dt
        if self.fired_at is not None:
            self.fired_at += dt


@dataclass(frozen=True)
class MocapConfig:
    system: str = "vicon"  # vicon | optitrack | qualisys | vrpn | mock
    host: str = "192.168.1.10"
    rigid_body: str = "glider"
    forward_axis: str = "+x"  # mocap axis along the flight direction x
    up_axis: str = "+z"  # mocap axis along z (up)
    body_forward_axis: str = "+x"  # body axis along the glider's nose
    connect_timeout_s: float = 3.0
    extra: tuple[tuple[str, str], ...] = ()  # more motioncapture connect arguments


def _axis(spec: str) -> np.ndarray:
    sign = -1.0 if spec.startswith("-") else 1.0
    v = np.zeros(3)
    v["xyz".index(spec[-1])] = sign
    return v


def quaternion_matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass
class Pose:
    """Planar pose (x, z, θ) stamped on arrival with a monotonic clock [s]."""

    t: float
    x: float
    z: float
    theta: float


class MocapClient:
    """Rigid-body poses from a `motioncapture` backend, mapped to the plane of motion.

    A reader thread blocks in `waitForNextFrame` (which releases the GIL and can wait forever
    when nothing streams) and queues stamped poses; `next_pose` waits with a timeout,
    `next_poses` also takes the ones queued behind it.
    """

    def __init__(self, config: MocapConfig) -> None:
        self.config = config
        self.fwd, self.up = _axis(config.forward_axis), _axis(config.up_axis)
        self.body_fwd = _axis(config.body_forward_axis)
        self.mc = None
        self._queue: queue.Queue[Pose] = queue.Queue(maxsize=64)
        self._stop = threading.Event()
        self._error: BaseException | None = None  # what ended the reader thread
        self._frames = 0  # frames the backend delivered, with or without our body
        self._others: list[str] = []  # the bodies of the last frame without ours
        self.where = f"mocap {config.system} at {config.host}"

    def connect(self) -> None:
        """Connect, start the reader and wait for the first frame, all within the timeout."""
        import motioncapture

        cfg = self.config
        args = {"hostname": cfg.host, **dict(cfg.extra)}
        box: dict = {}

        def connect_worker():
            try:
                box["mc"] = motioncapture.connect(cfg.system, args)
            except Exception as err:  # noqa: BLE001 - any backend error is the user's message
                box["err"] = err

        t0 = time.monotonic()
        if cfg.system != "mock":
            why = _probe_connect(cfg.system, args, cfg.connect_timeout_s)
            if why is not None:
                raise HardwareError(f"{self.where}: {why}")
        th = threading.Thread(target=connect_worker, daemon=True)
        th.start()
        th.join(max(cfg.connect_timeout_s - (time.monotonic() - t0), 0.0))
        if th.is_alive():
            raise HardwareError(f"{self.where}: no answer within {cfg.connect_timeout_s} s")
        if "err" in box:
            raise HardwareError(f"{self.where}: cannot connect ({_why(box['err'])})")
        self.attach(box["mc"], max(cfg.connect_timeout_s - (time.monotonic() - t0), 0.0))

    def attach(self, mc, timeout: float) -> None:
        """Start the reader on a connected backend `mc` (`motioncapture`'s interface:
        waitForNextFrame(), rigidBodies) and wait up to `timeout` [s] for its first frame."""
        self.mc = mc
        self._thread = threading.Thread(target=self._reader, daemon=True)
        self._thread.start()
        self._queue.put(self.next_pose(timeout=timeout))

    def _reader(self) -> None:
        name = self.config.rigid_body
        try:
            while not self._stop.is_set():
                self.mc.waitForNextFrame()
                t = time.monotonic()
                bodies = self.mc.rigidBodies
                self._frames += 1
                if name not in bodies:
                    self._others = sorted(str(b) for b in bodies)[:5]
                    time.sleep(0.001)
                    continue
                rb = bodies[name]
                q = rb.rotation
                x, z, th = self.pose(np.asarray(rb.position, float), (q.w, q.x, q.y, q.z))
                if self._queue.full():
                    self._queue.get_nowait()
                self._queue.put(Pose(t, x, z, th))
        except Exception as err:  # noqa: BLE001 - the backend's (e.g. a reset connection)
            self._error = err  # `next_pose` names it when the poses stop

    def pose(self, position: np.ndarray, rotation: tuple[float, float, float, float]) -> tuple:
        """(x, z, θ) from a mocap position and (w, x, y, z) rotation."""
        nose = quaternion_matrix(*rotation) @ self.body_fwd
        return (
            float(position @ self.fwd),
            float(position @ self.up),
            math.atan2(float(nose @ self.up), float(nose @ self.fwd)),
        )

    def next_pose(self, timeout: float = 0.1) -> Pose:
        """The next stamped pose; HardwareError when none comes within `timeout` [s]."""
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            if self._error is not None:
                raise HardwareError(f"{self.where}: stream lost ({_why(self._error)})") from None
            body = self.config.rigid_body
            if not self._frames:  # the server said nothing: not a naming problem
                why = "no frame at all (is the server streaming to this machine?)"
            else:
                others = ", ".join(repr(b) for b in self._others) or "none"
                why = f"frames, but no rigid body {body!r} in them (bodies seen: {others})"
            raise HardwareError(f"{self.where}: {why} within {timeout:.2f} s") from None

    def next_poses(self, timeout: float = 0.1) -> list[Pose]:
        """The next pose and every one queued behind it, oldest first: a control loop slower
        than the mocap (240 Hz mocap, `rate_hz: 120`) takes them all, so its newest pose is
        at most a frame old instead of a queue's length."""
        poses = [self.next_pose(timeout)]
        while True:
            try:
                poses.append(self._queue.get_nowait())
            except queue.Empty:
                return poses

    def discard_queued(self) -> None:
        """Drop the poses queued so far (while the PC planned: up to 64 frames, half a
        second old)."""
        while True:
            try:
                self._queue.get_nowait()
            except queue.Empty:
                return

    def close(self, timeout: float = 0.5) -> bool:
        """Stop the reader; True when it ended (a streaming backend returns each frame)."""
        self._stop.set()
        if getattr(self, "_thread", None) is None:
            return True
        self._thread.join(timeout)
        return not self._thread.is_alive()


#: Connect once and leave at once (the SDK's threads may never end by themselves).
_PROBE = (
    "import json, os, sys, motioncapture\n"
    "motioncapture.connect(sys.argv[1], json.loads(sys.argv[2]))\n"
    "os._exit(0)"
)


def _probe_connect(system: str, args: dict, timeout: float) -> str | None:
    """Connect once in a child process; None if it connected within `timeout` [s], else
    the reason. A backend's connect may hold the GIL and retry for ever (Vicon's SDK on a
    refused port or an unknown host), which no thread of ours could time out; a child can
    be killed."""
    cmd = [sys.executable, "-c", _PROBE, system, json.dumps(args)]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return f"no answer within {timeout} s"
    if out.returncode != 0:
        lines = out.stderr.strip().splitlines()
        return f"cannot connect ({lines[-1][:160] if lines else f'exit code {out.returncode}'})"
    return None


def _why(err: BaseException) -> str:
    return str(err).splitlines()[0] if str(err) else type(err).__name__
