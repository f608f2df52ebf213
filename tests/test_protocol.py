"""The relay protocol in Python and in the firmware's C++ core (compiled here with g++)."""

import shutil
import subprocess
from pathlib import Path

import pytest

from vpm_taichi.protocol import (
    CHANNELS,
    PRESSURE,
    FrameDecoder,
    crc16,
    encode_channels,
    encode_pressure,
    encode_status,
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
    )
    dec = FrameDecoder()
    frames = [f for i in range(0, len(stream), 3) for f in dec.feed(stream[i : i + 3])]
    assert [f.kind for f in frames] == [CHANNELS, PRESSURE, 0x82]
    assert frames[0].channels() == [1100, 1900, 1500]
    assert frames[1].pressure() == pytest.approx(-12.345)
    assert frames[2].status() == (10, 2, True)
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
    subprocess.run(
        [gxx, "-std=c++17", "-Wall", "-Werror", "-O1", "-o", str(exe), str(src)], check=True
    )
    return exe


def test_firmware_host_tests_pass(firmware_tests):
    out = subprocess.run([firmware_tests], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout
    assert "0 failed checks" in out.stdout


def test_firmware_decodes_what_python_encodes(firmware_tests):
    bad = bytearray(encode_channels([1300, 1700], 9))
    bad[-1] ^= 0xFF
    stream = b"\x17" + encode_channels([1100, 1900, 1500, 1234], 1) + bytes(bad)
    stream += encode_channels([1000, 2000], 2)
    out = (
        subprocess.run([firmware_tests, "--decode"], input=stream, capture_output=True, check=True)
        .stdout.decode()
        .split("\n")
    )
    assert out[:3] == ["CH 1100 1900 1500 1234", "CH 1000 2000", "GOOD 2 BAD 1"]
