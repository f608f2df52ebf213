"""The PC ↔ relay (Arduino Nano) serial protocol. `firmware/relay/relay_core.h` is its C++ twin.

Frame: 0xA5 0x5A | type | seq | len | payload (len ≤ 32) | CRC-16/CCITT-FALSE over
type..payload, little-endian. After a reset the relay prints the line ``READY vpm-relay <v>``.

PC → relay:   CHANNELS (0x01): len/2 × uint16 LE pulse widths [µs], channel 1 first.
              CONFIG (0x02): uint16 neutral, min, max [µs], sent after READY (and again
              until STATUS says it was taken): the relay's failsafe neutral and clamp
              (taken if 1000 ≤ min ≤ neutral ≤ max ≤ 2000).
relay → PC:   PRESSURE (0x81): int32 LE [mPa];  STATUS (0x82): uint16 good, uint16 bad,
              uint8 flags: bit 0 failsafe (neutral held after 100 ms without a valid frame),
              bit 1 configured (a CONFIG taken since the relay booted; firmware 3 on).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import NamedTuple

SYNC = b"\xa5\x5a"
MAX_PAYLOAD = 32
CHANNELS, CONFIG, PRESSURE, STATUS = 0x01, 0x02, 0x81, 0x82
READY_PREFIX = b"READY vpm-relay"


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF); crc16(b"123456789") == 0x29B1."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def encode(kind: int, seq: int, payload: bytes) -> bytes:
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    body = bytes([kind, seq & 0xFF, len(payload)]) + payload
    return SYNC + body + struct.pack("<H", crc16(body))


def encode_channels(pulses_us: list[int], seq: int) -> bytes:
    """A CHANNELS frame; pulse widths are clipped to the uint16 range."""
    clipped = [min(max(int(p), 0), 0xFFFF) for p in pulses_us]
    return encode(CHANNELS, seq, struct.pack(f"<{len(clipped)}H", *clipped))


def encode_config(neutral_us: int, min_us: int, max_us: int, seq: int) -> bytes:
    """A CONFIG frame: the relay's failsafe neutral and its pulse clamp [µs]."""
    return encode(CONFIG, seq, struct.pack("<3H", neutral_us, min_us, max_us))


def encode_pressure(pascal: float, seq: int) -> bytes:
    """A PRESSURE frame in mPa, clipped to the int32 range (±2.1 MPa)."""
    mpa = min(max(int(round(pascal * 1000)), -(2**31)), 2**31 - 1)
    return encode(PRESSURE, seq, struct.pack("<i", mpa))


def encode_status(good: int, bad: int, failsafe: bool, seq: int, configured: bool = False) -> bytes:
    flags = int(bool(failsafe)) | (2 if configured else 0)
    return encode(STATUS, seq, struct.pack("<HHB", good & 0xFFFF, bad & 0xFFFF, flags))


class Status(NamedTuple):
    """A STATUS report: frames the relay decoded (good) and dropped (bad), whether its
    failsafe holds neutral, and whether it has taken a CONFIG since it booted (firmware 3;
    earlier firmware sends 0 there)."""

    good: int
    bad: int
    failsafe: bool
    configured: bool


class ProtocolError(ValueError):
    """A CRC-valid frame whose payload does not fit its type (wrong length)."""


@dataclass
class Frame:
    """A CRC-valid frame. Its accessors raise `ProtocolError` when the payload's length does
    not fit the type: the CRC proves the bytes arrived as sent, not that the sender is ours."""

    kind: int
    seq: int
    payload: bytes

    def channels(self) -> list[int]:
        n = len(self.payload)
        if n == 0 or n % 2:
            raise ProtocolError(f"CHANNELS frame of {n} bytes: need an even number, >= 2")
        return list(struct.unpack(f"<{n // 2}H", self.payload))

    def pressure(self) -> float:
        if len(self.payload) != 4:
            raise ProtocolError(f"PRESSURE frame of {len(self.payload)} bytes: need 4")
        return struct.unpack("<i", self.payload)[0] / 1000.0

    def status(self) -> Status:
        if len(self.payload) != 5:
            raise ProtocolError(f"STATUS frame of {len(self.payload)} bytes: need 5")
        good, bad, flags = struct.unpack("<HHB", self.payload)
        return Status(good, bad, bool(flags & 1), bool(flags & 2))


class FrameDecoder:
    """Incremental decoder: feed bytes, get whole frames; resynchronizes on garbage.

    `corrupted` counts frames whose CRC or length failed; `skipped` bytes outside frames;
    `ready_lines` the relay's READY lines among those (a frame's payload is not one).
    """

    def __init__(self) -> None:
        self.buf = bytearray()
        self.corrupted = 0
        self.skipped = 0
        self.ready_lines = 0
        self._outside = b""  # the last bytes skipped: a READY line split across feeds

    def feed(self, data: bytes) -> list[Frame]:
        self.buf += data
        frames = []
        while True:
            i = self.buf.find(SYNC)
            if i < 0:
                self._skip(len(self.buf) - (1 if self.buf[-1:] == SYNC[:1] else 0))
                return frames
            self._skip(i)
            if len(self.buf) < 5:
                return frames
            n = self.buf[4]
            if n > MAX_PAYLOAD:
                self.corrupted += 1
                del self.buf[:2]
                continue
            if len(self.buf) < 7 + n:
                return frames
            body = bytes(self.buf[2 : 5 + n])
            (crc,) = struct.unpack("<H", self.buf[5 + n : 7 + n])
            if crc != crc16(body):
                self.corrupted += 1
                del self.buf[:2]
                continue
            frames.append(Frame(body[0], body[1], body[3:]))
            del self.buf[: 7 + n]

    def _skip(self, n: int) -> None:
        if n <= 0:
            return
        self.skipped += n
        self._outside = (self._outside + bytes(self.buf[:n]))[-2 * len(READY_PREFIX) :]
        if READY_PREFIX in self._outside:
            self.ready_lines += 1
            self._outside = b""
        del self.buf[:n]
