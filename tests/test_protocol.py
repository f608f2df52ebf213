"""The relay protocol in Python and in the firmware's C++ core (compiled here with g++)."""

import shutil
import struct
import subprocess
from pathlib import Path

import pytest
import serial
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vpm_taichi.hardware import ElevatorCalibration, HardwareError, RelayConfig, RelayLink
from vpm_taichi.protocol import (
    CHANNELS,
    CONFIG,
    MAX_PAYLOAD,
    PRESSURE,
    STATUS,
    FrameDecoder,
    ProtocolError,
    crc16,
    encode,
    encode_channels,
    encode_pressure,
    encode_status,
)

#: Fuzzing budget: fixed examples (derandomized) so that the suite is reproducible and bounded.
FUZZ = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

FIRMWARE = Path(__file__).resolve().parent.parent / "firmware"


def test_crc_reference_value():
    assert crc16(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE check value


def test_frames_round_trip_through_garbage_and_split_reads():
    stream = (
        b"\x00\xa5garbage"
        + encode_channels([1100, 1900, 1500], 1)
        + encode_pressure(-12.345, 2)
        + encode_status(10, 2, True, 3)
        + encode_status(11, 2, False, 4, configured=True)
    )
    dec = FrameDecoder()
    frames = [f for i in range(0, len(stream), 3) for f in dec.feed(stream[i : i + 3])]
    assert [f.kind for f in frames] == [CHANNELS, PRESSURE, 0x82, 0x82]
    assert frames[0].channels() == [1100, 1900, 1500]
    assert frames[1].pressure() == pytest.approx(-12.345)
    assert frames[2].status() == (10, 2, True, False)
    assert frames[3].status() == (11, 2, False, True)
    assert dec.corrupted == 0 and dec.skipped == 9


def test_corrupted_frames_are_dropped_and_counted():
    good = encode_channels([1500] * 8, 5)
    bad = bytearray(encode_channels([1200] * 8, 6))
    bad[8] ^= 0x01
    dec = FrameDecoder()
    frames = dec.feed(bytes(bad) + good + bytes(bad))
    assert [f.seq for f in frames] == [5]
    assert dec.corrupted == 2


@pytest.fixture(scope="module")
def firmware_tests(tmp_path_factory):
    gxx = shutil.which("g++")
    assert gxx, "g++ is needed to build the firmware's host tests"
    exe = tmp_path_factory.mktemp("fw") / "test_relay_core"
    src = FIRMWARE / "test" / "test_relay_core.cpp"
    # The sanitizers turn any out-of-bounds access or undefined behaviour into a failed run.
    flags = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g"]
    subprocess.run(
        [gxx, "-std=c++17", "-Wall", "-Werror", "-O1", *flags, "-o", str(exe), str(src)],
        check=True,
    )
    return exe


def _firmware_decode(exe, stream: bytes) -> tuple[list[tuple[int, int, bytes]], list[int]]:
    """Frames the firmware's parser finds in `stream`, and its closing counters line."""
    out = subprocess.run([exe, "--decode"], input=stream, capture_output=True, check=True)
    assert not out.stderr, out.stderr.decode()  # a sanitizer report
    lines = out.stdout.decode().split("\n")
    frames = []
    for line in lines[:-2]:
        _, kind, seq, *hexes = line.split(" ")
        frames.append((int(kind), int(seq), bytes.fromhex(hexes[0] if hexes else "")))
    last = lines[-2].split(" ")
    assert last[0] == "GOOD" and last[8] == "CH", last
    return frames, [int(last[1]), int(last[3]), int(last[5]), int(last[7]), *map(int, last[9:])]


def test_firmware_host_tests_pass(firmware_tests):
    out = subprocess.run([firmware_tests], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout
    assert "0 failed checks" in out.stdout


def test_firmware_decodes_what_python_encodes(firmware_tests):
    bad = bytearray(encode_channels([1300, 1700], 9))
    bad[-1] ^= 0xFF
    stream = b"\x17" + encode_channels([1100, 1900, 1500, 1234], 1) + bytes(bad)
    stream += encode_channels([1000, 2000], 2)
    frames, counters = _firmware_decode(firmware_tests, stream)
    assert [f[2] for f in frames] == [
        encode_channels([1100, 1900, 1500, 1234], 1)[5:-2],
        encode_channels([1000, 2000], 2)[5:-2],
    ]
    good, bad, applied, configured, *ch = counters
    assert (good, bad, applied, configured) == (2, 1, 2, 0)
    assert ch == [1000, 2000, 1500, 1234, 1500, 1500, 1500, 1500]


def test_the_relay_takes_the_missions_neutral_and_clamp(firmware_tests):
    """The link configures the relay after READY: its failsafe then holds the trimmed
    neutral (it held 1500 µs, 6.5° of elevator with neutral_us 1560) and clamps to min/max."""
    cal = ElevatorCalibration(neutral_us=1560, min_us=1100, max_us=1800)
    port = serial.serial_for_url("loop://", timeout=0.05)
    port.write(b"READY vpm-relay 2\r\n")
    link = RelayLink(RelayConfig(port="loop://", ready_timeout_s=1.0, calibration=cal), port=port)
    link.open()
    sent = port.read(4096)  # loop:// hands the link's own bytes back
    _, (good, bad, applied, configured, *ch) = _firmware_decode(firmware_tests, sent)
    assert (good, configured, applied) == (1, 1, 0) and ch == [1560] * 8
    link.send_pulses([900, 1900])
    _, (_, _, applied, _, *ch) = _firmware_decode(firmware_tests, sent + port.read(4096))
    assert applied == 1 and ch[:3] == [1100, 1800, 1560]


def test_a_relay_on_the_old_firmware_is_refused_when_it_would_ignore_the_trim():
    """Firmware 1 drops CONFIG: its failsafe would hold 1500 µs whatever the mission says."""
    for cal, refused in (
        (ElevatorCalibration(neutral_us=1560), True),
        (ElevatorCalibration(), False),
    ):
        port = serial.serial_for_url("loop://", timeout=0.05)
        port.write(b"READY vpm-relay 1\r\n")
        link = RelayLink(RelayConfig(port="loop://", ready_timeout_s=1.0, calibration=cal), port)
        if refused:
            with pytest.raises(HardwareError, match="firmware vpm-relay 1, whose failsafe holds"):
                link.open()
        else:
            link.open()


# --- fuzzing: streams of whole, corrupted and truncated frames among garbage --------------

_KINDS = st.sampled_from([CHANNELS, CONFIG, PRESSURE, STATUS]) | st.integers(0, 255)
_frame = st.builds(
    lambda kind, seq, payload: encode(kind, seq, payload),
    _KINDS,
    st.integers(0, 255),
    st.binary(max_size=MAX_PAYLOAD),
)
_garbage = st.binary(max_size=40) | st.lists(
    st.sampled_from([0xA5, 0x5A, 0x00, 0xFF, 0x20]), max_size=12
).map(bytes)


@st.composite
def _stream(draw) -> tuple[bytes, list[bytes]]:
    """A byte stream and the whole frames in it, in order."""
    data, whole = b"", []
    for _ in range(draw(st.integers(0, 12))):
        f = draw(_frame)
        how = draw(st.sampled_from(["whole", "whole", "corrupt", "truncate", "garbage"]))
        if how == "whole":
            data += f
            whole.append(f)
        elif how == "corrupt":  # one byte changed after the sync: the CRC always sees it
            i = draw(st.integers(2, len(f) - 1))
            data += f[:i] + bytes([f[i] ^ draw(st.integers(1, 255))]) + f[i + 1 :]
        elif how == "truncate":
            data += f[: draw(st.integers(1, len(f) - 1))]
        else:
            data += draw(_garbage)
    # Enough trailing bytes that a frame claimed by a cut one at the end is resolved.
    return data + bytes(7 + MAX_PAYLOAD), whole


def _python_decode(stream: bytes, chunk: int) -> tuple[list, FrameDecoder]:
    dec = FrameDecoder()
    frames = [f for i in range(0, len(stream), chunk) for f in dec.feed(stream[i : i + chunk])]
    return [(f.kind, f.seq, f.payload) for f in frames], dec


@FUZZ
@given(_stream(), st.integers(1, 64))
def test_fuzz_python_decoder_delivers_every_whole_frame(sample, chunk):
    stream, whole = sample
    frames, _ = _python_decode(stream, chunk)
    assert frames == [(f[2], f[3], f[5:-2]) for f in whole]


def _applied(frames) -> list[list[int]]:
    """CHANNELS frames the relay applies: an even length of at least one channel."""
    return [
        list(struct.unpack(f"<{len(p) // 2}H", p))
        for k, _, p in frames
        if k == CHANNELS and len(p) >= 2 and len(p) % 2 == 0
    ]


@settings(FUZZ, max_examples=120)
@given(_stream())
def test_fuzz_firmware_parser_matches_python_under_sanitizers(firmware_tests, sample):
    stream, _ = sample
    py_frames, dec = _python_decode(stream, 7)
    fw_frames, (good, bad, applied, configured, *ch) = _firmware_decode(firmware_tests, stream)
    assert fw_frames == py_frames
    assert (good, bad) == (len(py_frames), dec.corrupted)
    # Only a frame with channels sets them and feeds the failsafe; the last one stays. A
    # CONFIG in range sets the clamp, and the neutral while no channels were applied.
    neutral, lo, hi, fed, taken = 1500, 1000, 2000, False, 0
    expected = [1500] * 8
    for kind, _, p in py_frames:
        if kind == CONFIG and len(p) == 6:
            n, a, b = struct.unpack("<3H", p)
            if 1000 <= a <= n <= b <= 2000:
                neutral, lo, hi, taken = n, a, b, taken + 1
                expected = expected if fed else [neutral] * 8
        elif kind == CHANNELS and len(p) >= 2 and len(p) % 2 == 0:
            c = struct.unpack(f"<{len(p) // 2}H", p)[:8]
            expected[: len(c)] = [min(max(v, lo), hi) for v in c]
            fed = True
    assert applied == len(_applied(py_frames)) and configured == taken
    assert ch == expected


@FUZZ
@given(st.lists(st.tuples(st.integers(0, 255), st.binary(max_size=MAX_PAYLOAD)), max_size=20))
def test_fuzz_any_crc_valid_frame_is_handled_by_the_link(frames):
    """PRESSURE frames of any length, and frames of any type, reach `RelayLink.pressures`:
    the 4-byte PRESSURE frames are read, the 5-byte STATUS ones kept as reports, every other
    one dropped, none raises."""
    port = serial.serial_for_url("loop://", timeout=0.01)
    link = RelayLink(RelayConfig(port="loop://"), port=port)
    port.write(b"".join(encode(k, i, p) for i, (k, p) in enumerate(frames)))
    good = [p for k, p in frames if k == PRESSURE and len(p) == 4]
    got = link.pressures(wait_for=len(good))  # the readings; the other frames do not count
    assert got == [struct.unpack("<i", p)[0] / 1000.0 for p in good]
    assert link.malformed == sum(
        (k == PRESSURE and len(p) != 4) or (k == STATUS and len(p) != 5) for k, p in frames
    )
    assert link.take_reports() == [
        struct.unpack("<HHB", p)[:2] + (bool(p[4] & 1), bool(p[4] & 2))
        for k, p in frames
        if k == STATUS and len(p) == 5
    ]


@FUZZ
@given(st.integers(0, 255), st.binary(max_size=MAX_PAYLOAD))
def test_fuzz_frame_accessors_read_or_refuse(kind, payload):
    dec = FrameDecoder()
    (frame,) = dec.feed(encode(kind, 0, payload))
    for read in (frame.channels, frame.pressure, frame.status):
        try:
            read()
        except ProtocolError as err:
            assert "bytes" in str(err) and "\n" not in str(err)


def test_channel_pulses_are_clipped_to_the_frame_range():
    (frame,) = FrameDecoder().feed(encode_channels([70000, -5, 1500], 3))
    assert frame.channels() == [0xFFFF, 0, 1500]


def test_the_decoder_counts_ready_lines_between_frames_not_inside_them():
    """A relay that boots again says READY between its frames; a frame whose payload spells
    the same bytes (hypothesis found one) is a frame, not a restart."""
    dec = FrameDecoder()
    inside = encode(PRESSURE, 0, b"READY vpm-relay")
    assert len(dec.feed(inside)) == 1 and dec.ready_lines == 0
    got = dec.feed(encode_pressure(1.0, 1) + b"\x00READY vpm-")
    got += dec.feed(b"relay 2\r\n" + encode_pressure(2.0, 2))  # split across two reads
    assert [f.pressure() for f in got] == [1.0, 2.0] and dec.ready_lines == 1
