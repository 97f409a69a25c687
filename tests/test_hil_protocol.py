"""The serial protocol: round trips, known CRC, every kind of bad frame rejected, fuzzed input."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softctl.hil import protocol as p


def test_crc16_ccitt_false_check_value():
    assert p.crc16(b"123456789") == 0x29B1   # the catalogue check value


def _crc_bitwise(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE written out bit by bit, independently of the library's."""
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


@given(st.binary(max_size=300))
def test_crc16_matches_the_bitwise_definition(data):
    assert p.crc16(data) == _crc_bitwise(data)


@given(st.binary(max_size=600))
def test_cobs_round_trip_and_no_zero_bytes(data):
    encoded = p.cobs_encode(data)
    assert 0 not in encoded
    assert p.cobs_decode(encoded) == data
    assert len(encoded) <= len(data) + 1 + len(data) // 254 + 1


@pytest.mark.parametrize("type_, payload", [
    (p.HELLO, b""), (p.SETPOINTS, p.pack_setpoints([0, 0.25, 0.5, 1.0])), (p.VENT, b""),
    (p.STATUS_REPLY, p.pack_status([0.1, 0, 0, 0.9], p.FAULT_WATCHDOG, 7)),
    (p.HELLO_REPLY, p.pack_hello((1, 2, 3), 4, 250))])
def test_frames_round_trip_through_the_reader(type_, payload):
    wire = p.encode_frame(type_, 200, payload)
    assert wire.endswith(b"\x00") and 0 not in wire[:-1]
    reader = p.FrameReader()
    # delivered in pieces, between idle delimiters
    frames = reader.feed(b"\x00" + wire[:3]) + reader.feed(wire[3:] + b"\x00")
    assert frames == [p.Frame(type_, 200, payload)] and reader.n_rejected == 0


def test_setpoint_scaling_and_status_fields():
    sp = p.unpack_setpoints(p.pack_setpoints([0.0, 0.5, 1.0, 2.0]))
    assert np.allclose(sp, [0, 0.5, 1, 1], atol=1 / 65535)
    status = p.unpack_status(p.pack_status([0.2, 0.0, 0.0, 0.0], p.FAULT_VENTED | p.FAULT_BAD_FRAME, 3))
    assert status.vented and not status.watchdog_vented and status.rejected == 3
    hello = p.unpack_hello(p.pack_hello((1, 0, 4), 4, 250))
    assert hello.version == (1, 0, 4) and hello.watchdog_ms == 250
    with pytest.raises(ValueError):
        p.pack_setpoints([0.1, np.nan, 0, 0])


def corrupt(wire: bytes, index: int, value: int) -> bytes:
    body = bytearray(wire[:-1])
    body[index % len(body)] ^= value or 1
    body = bytes(b if b else 1 for b in body)   # keep it one frame
    return body + b"\x00"


@pytest.mark.parametrize("mutation", ["crc", "length", "type", "truncate", "long"])
def test_bad_frames_are_rejected_and_counted(mutation):
    good = p.encode_frame(p.SETPOINTS, 5, p.pack_setpoints([0.1, 0.2, 0.3, 0.4]))
    packet = bytearray(p.cobs_decode(good[:-1]))
    if mutation == "crc":
        wire = corrupt(good, 4, 0x10)
    elif mutation == "length":        # a consistent frame whose length is wrong for its type
        packet = bytearray([p.SETPOINTS, 5, 2, 1, 2])
        packet += p.crc16(bytes(packet)).to_bytes(2, "little")
        wire = p.cobs_encode(bytes(packet)) + b"\x00"
    elif mutation == "type":
        packet = bytearray([0x7E, 5, 0])
        packet += p.crc16(bytes(packet)).to_bytes(2, "little")
        wire = p.cobs_encode(bytes(packet)) + b"\x00"
    elif mutation == "truncate":
        wire = good[:-4] + b"\x00"
    else:
        wire = b"\x07" * 200 + b"\x00"
    reader = p.FrameReader()
    assert reader.feed(wire + good) == [p.decode_packet(good[:-1])]   # the next good frame still goes through
    assert reader.n_rejected == 1 and reader.last_error


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_fuzzed_bytes_never_crash_and_never_yield_a_bad_frame(noise):
    reader = p.FrameReader()
    for frame in reader.feed(noise + b"\x00"):
        # anything accepted is a well-formed message of a known type
        assert len(frame.payload) == p.PAYLOAD_LENGTHS[frame.type]
    good = p.encode_frame(p.STATUS, 9)
    assert reader.feed(b"\x00" + good) == [p.Frame(p.STATUS, 9, b"")]
