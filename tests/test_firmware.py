"""The firmware: it builds for the ATmega2560, and its C protocol agrees with the Python one.

The C protocol code (hil/firmware/protocol.c) is compiled for this machine and
called through ctypes on random frames, corrupted frames and fuzzed bytes.
"""

import ctypes
import shutil
import subprocess
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softctl.hil import protocol as p

FIRMWARE = Path(__file__).resolve().parents[1] / "hil" / "firmware"


def _build(tmp_path_factory, *defines):
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler for the host")
    lib = tmp_path_factory.mktemp("fw") / "protocol.so"
    subprocess.run([cc, "-O2", "-shared", "-fPIC", "-std=c99", "-Wall", "-Werror", *defines, "-o", str(lib),
                    str(FIRMWARE / "protocol.c")], check=True)
    lib = ctypes.CDLL(str(lib))
    lib.crc16_ccitt.restype = lib.setpoint_limit_ceiling.restype = ctypes.c_uint16
    lib.encode_frame.restype = lib.decode_frame.restype = ctypes.c_uint8
    lib.limit_accepted.restype = lib.clamp_setpoints.restype = ctypes.c_uint8
    return lib


@pytest.fixture(scope="module")
def c_protocol(tmp_path_factory):
    return _build(tmp_path_factory)


@pytest.fixture(scope="module")
def c_protocol_low_ceiling(tmp_path_factory):
    """protocol.c built as `make CEILING=40000` builds the firmware."""
    return _build(tmp_path_factory, "-DSETPOINT_LIMIT_CEILING=40000u")


class CFrame(ctypes.Structure):
    _fields_ = [("type", ctypes.c_uint8), ("seq", ctypes.c_uint8), ("length", ctypes.c_uint8),
                ("payload", ctypes.c_uint8 * 11)]


def c_encode(lib, type_, seq, payload):
    out = (ctypes.c_uint8 * 32)()
    n = lib.encode_frame(type_, seq, (ctypes.c_uint8 * 11)(*payload), len(payload), out)
    return bytes(out[:n])


def c_decode(lib, encoded):
    frame = CFrame()
    ok = lib.decode_frame((ctypes.c_uint8 * max(1, len(encoded)))(*encoded), len(encoded), ctypes.byref(frame))
    return p.Frame(frame.type, frame.seq, bytes(frame.payload[:frame.length])) if ok else None


messages = st.sampled_from(sorted(p.PAYLOAD_LENGTHS)).flatmap(
    lambda t: st.tuples(st.just(t), st.integers(0, 255), st.binary(min_size=p.PAYLOAD_LENGTHS[t],
                                                                  max_size=p.PAYLOAD_LENGTHS[t])))


@settings(max_examples=300, deadline=None)
@given(messages)
def test_c_and_python_encode_the_same_bytes_and_decode_each_other(c_protocol, message):
    type_, seq, payload = message
    wire = p.encode_frame(type_, seq, payload)
    assert c_encode(c_protocol, type_, seq, payload) == wire
    assert c_decode(c_protocol, wire[:-1]) == p.Frame(type_, seq, payload)


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=1, max_size=24))
def test_c_decoder_accepts_exactly_what_python_accepts(c_protocol, noise):
    noise = bytes(b for b in noise if b) or b"\x01"
    try:
        expected = p.decode_packet(noise)
    except p.ProtocolError:
        expected = None
    assert c_decode(c_protocol, noise) == expected


def test_c_crc_matches(c_protocol):
    data = b"123456789"
    assert c_protocol.crc16_ccitt((ctypes.c_uint8 * 9)(*data), 9) == p.crc16(data) == 0x29B1


def test_firmware_builds_for_the_atmega2560(tmp_path):
    if shutil.which("avr-gcc") is None:
        pytest.skip("avr-gcc not installed (.ci/run installs gcc-avr and avr-libc and builds it)")
    done = subprocess.run(["make", "-C", str(FIRMWARE), f"BUILD={tmp_path}"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    hex_file = tmp_path / "firmware.hex"
    assert hex_file.exists() and hex_file.read_text().startswith(":")


@settings(max_examples=300, deadline=None)
@given(st.lists(st.integers(0, 65535), min_size=4, max_size=4), st.integers(0, 65535))
def test_c_and_python_clamp_setpoints_alike(c_protocol, raw, limit):
    values = (ctypes.c_uint16 * 4)(*raw)
    clamped = c_protocol.clamp_setpoints(values, 4, limit)
    expected, any_clamped = p.clamp_setpoints(raw, limit)
    assert list(values) == expected.tolist() and bool(clamped) == any_clamped
    assert bool(clamped) == any(v > limit for v in raw)


def test_the_limit_command_is_range_checked_in_c_and_python(c_protocol, c_protocol_low_ceiling):
    assert c_protocol.setpoint_limit_ceiling() == p.LIMIT_CEILING
    for requested in (0, 1, p.LIMIT_MIN - 1, p.LIMIT_MIN, 30000, 40000, 40001, 65535):
        assert bool(c_protocol.limit_accepted(requested)) == p.limit_accepted(requested)
        assert bool(c_protocol_low_ceiling.limit_accepted(requested)) == p.limit_accepted(requested, 40000)
    assert not c_protocol_low_ceiling.limit_accepted(40001) and c_protocol_low_ceiling.limit_accepted(40000)
    assert not c_protocol.limit_accepted(p.LIMIT_MIN - 1)
