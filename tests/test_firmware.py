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


@pytest.fixture(scope="module")
def c_protocol(tmp_path_factory):
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler for the host")
    lib = tmp_path_factory.mktemp("fw") / "protocol.so"
    subprocess.run([cc, "-O2", "-shared", "-fPIC", "-std=c99", "-Wall", "-Werror", "-o", str(lib),
                    str(FIRMWARE / "protocol.c")], check=True)
    lib = ctypes.CDLL(str(lib))
    lib.crc16_ccitt.restype = ctypes.c_uint16
    lib.encode_frame.restype = lib.decode_frame.restype = ctypes.c_uint8
    return lib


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
