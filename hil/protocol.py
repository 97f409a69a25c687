"""The serial protocol between the host and the valve board (Arduino MEGA), defined once here.

Wire format
-----------
Every message is one *frame*: a packet, COBS-encoded (so it holds no zero
byte), followed by a single ``0x00`` delimiter. The packet is::

    offset  size  field
    0       1     type      (below)
    1       1     seq       sequence number, 0..255, chosen by the host and echoed
    2       1     length    payload length N in bytes
    3       N     payload   little-endian fields, by type
    3 + N   2     crc       CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) of bytes 0 .. 2 + N,
                            little-endian

A receiver drops (and counts) a frame whose COBS decoding fails, whose crc
does not match, whose length field disagrees with the packet, or whose length
is not the one its type requires; it never acts on one.

Messages
--------
::

  host -> board:

  HELLO (0x01, 0 bytes)       ask for the firmware's identity
  SETPOINTS (0x02, 8 bytes)   four chamber set-points, uint16 each, 0 = vented,
                                  65535 = full supply pressure, chambers I, II, III, IV
  VENT (0x03, 0 bytes)        vent every chamber now
  STATUS (0x04, 0 bytes)      ask for the status
  SET_LIMIT (0x05, 2 bytes)   the set-point limit, uint16 (see below)

  board -> host:

  HELLO_REPLY (0x81, 8 bytes) firmware version major, minor, patch (uint8 each),
                                  number of chambers (uint8), watchdog period in ms (uint16),
                                  the set-point limit in force (uint16)
  STATUS_REPLY (0x82, 11 bytes) the set-points applied now (4 x uint16), the
                                  fault flags (uint8, below), and the count of frames
                                  rejected since power-up (uint16)

The board answers every valid frame with one reply carrying the same ``seq``:
``HELLO_REPLY`` to ``HELLO``, ``STATUS_REPLY`` to the others.

Fault flags: bit 0 ``WATCHDOG``: the board vented because no valid command
arrived within the watchdog period (cleared by the next ``SETPOINTS``); bit 1
``VENTED``: a ``VENT`` command vented it (cleared likewise); bit 2
``BAD_FRAME``: a frame was rejected since the last reply; bit 3 ``CLAMPED``:
a set-point above the limit was clamped to it (cleared by a ``SETPOINTS``
within the limit); bit 4 ``LIMIT_REFUSED``: the last ``SET_LIMIT`` was out of
range and changed nothing (reported once).

Set-point limit (defence in depth beside the host's own checks): the board
clamps every set-point to a limit it keeps itself. It starts at the build's
ceiling (``SETPOINT_LIMIT_CEILING``, ``make CEILING=N``, full scale by
default); ``SET_LIMIT`` sets it within ``[LIMIT_MIN, ceiling]`` (``LIMIT_MIN``
= 64, one PWM step), else it is refused. :func:`clamp_setpoints` and
:func:`limit_accepted` are the rule, in Python and (``protocol.c``) in C.

The firmware (``hil/firmware/``) implements the same format in C.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

import numpy as np

__all__ = ["HELLO", "SETPOINTS", "VENT", "STATUS", "HELLO_REPLY", "STATUS_REPLY",
           "SET_LIMIT", "FAULT_WATCHDOG", "FAULT_VENTED", "FAULT_BAD_FRAME", "FAULT_CLAMPED",
           "FAULT_LIMIT_REFUSED", "PAYLOAD_LENGTHS", "LIMIT_MIN", "LIMIT_CEILING", "limit_accepted",
           "clamp_setpoints", "pack_limit", "unpack_limit", "setpoint_counts",
           "Frame", "ProtocolError", "crc16", "cobs_encode", "cobs_decode", "encode_frame",
           "decode_packet", "FrameReader", "pack_setpoints", "unpack_setpoints", "Status",
           "unpack_status", "pack_status", "Hello", "unpack_hello", "pack_hello"]

HELLO, SETPOINTS, VENT, STATUS, SET_LIMIT = 0x01, 0x02, 0x03, 0x04, 0x05
HELLO_REPLY, STATUS_REPLY = 0x81, 0x82
PAYLOAD_LENGTHS = {HELLO: 0, SETPOINTS: 8, VENT: 0, STATUS: 0, SET_LIMIT: 2, HELLO_REPLY: 8,
                   STATUS_REPLY: 11}
FAULT_WATCHDOG, FAULT_VENTED, FAULT_BAD_FRAME = 0x01, 0x02, 0x04
FAULT_CLAMPED, FAULT_LIMIT_REFUSED = 0x08, 0x10
MAX_PACKET = 3 + max(PAYLOAD_LENGTHS.values()) + 2
SETPOINT_FULL_SCALE = 65535
LIMIT_MIN, LIMIT_CEILING = 64, SETPOINT_FULL_SCALE   # the firmware's defaults (protocol.h)


class ProtocolError(ValueError):
    """A frame that must be dropped: bad COBS, crc, length or type."""


@dataclass(frozen=True)
class Frame:
    type: int
    seq: int
    payload: bytes


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor.

    The standard library's ``binascii.crc_hqx`` is exactly this CRC (with ``0xFFFF`` as its
    start value), in C: about 0.1 us a frame against 12 us for a Python loop. The firmware's
    C version is checked against it in ``tests/test_firmware.py``.
    """
    return binascii.crc_hqx(bytes(data), crc)


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: ``data`` without zero bytes, at most 1 + len/254 longer."""
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of :func:`cobs_encode`; raises :class:`ProtocolError` on malformed input."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise ProtocolError("zero byte inside a COBS frame")
        end = i + code
        block = data[i + 1:end]
        if len(block) != code - 1 or 0 in block:
            raise ProtocolError("truncated or invalid COBS block")
        out += block
        i = end
        if code != 255 and i < n:
            out.append(0)
    return bytes(out)


def encode_frame(type_: int, seq: int, payload: bytes = b"") -> bytes:
    """The bytes on the wire for one message, delimiter included."""
    if type_ not in PAYLOAD_LENGTHS:
        raise ValueError(f"unknown message type 0x{type_:02x}")
    if len(payload) != PAYLOAD_LENGTHS[type_]:
        raise ValueError(f"type 0x{type_:02x} carries {PAYLOAD_LENGTHS[type_]} bytes, got {len(payload)}")
    packet = bytes([type_, seq & 0xFF, len(payload)]) + payload
    packet += struct.pack("<H", crc16(packet))
    return cobs_encode(packet) + b"\x00"


def decode_packet(encoded: bytes) -> Frame:
    """One frame's bytes (without the delimiter) -> :class:`Frame`, or :class:`ProtocolError`."""
    if not encoded:
        raise ProtocolError("empty frame")
    if len(encoded) > MAX_PACKET + 2:
        raise ProtocolError("frame too long")
    packet = cobs_decode(encoded)
    if len(packet) < 5:
        raise ProtocolError("frame too short")
    type_, seq, length = packet[0], packet[1], packet[2]
    if len(packet) != 5 + length:
        raise ProtocolError("length field disagrees with the frame")
    (crc,) = struct.unpack("<H", packet[-2:])
    if crc != crc16(packet[:-2]):
        raise ProtocolError("crc mismatch")
    if type_ not in PAYLOAD_LENGTHS:
        raise ProtocolError(f"unknown type 0x{type_:02x}")
    if length != PAYLOAD_LENGTHS[type_]:
        raise ProtocolError(f"wrong length {length} for type 0x{type_:02x}")
    return Frame(type_, seq, bytes(packet[3:3 + length]))


class FrameReader:
    """Incremental decoder: ``feed(bytes)`` returns the frames completed, counting rejects.

    Bytes are buffered until a delimiter. A run longer than any valid frame
    is dropped up to the next delimiter and counted as one reject, so a noisy
    line cannot grow the buffer.
    """

    def __init__(self):
        self._buffer = bytearray()
        self._overflow = False
        self.n_frames = 0
        self.n_rejected = 0
        self.last_error = ""

    def feed(self, data: bytes) -> list[Frame]:
        frames = []
        for byte in data:
            if byte != 0:
                if len(self._buffer) < MAX_PACKET + 2:
                    self._buffer.append(byte)
                else:
                    self._overflow = True
                continue
            if self._overflow:
                self._reject("frame too long")
            elif self._buffer:                 # idle delimiters are allowed
                try:
                    frames.append(decode_packet(bytes(self._buffer)))
                    self.n_frames += 1
                except ProtocolError as exc:
                    self._reject(str(exc))
            self._buffer.clear()
            self._overflow = False
        return frames

    def _reject(self, why: str) -> None:
        self.n_rejected += 1
        self.last_error = why


def setpoint_counts(values) -> np.ndarray:
    """Four set-points in [0, 1] -> their uint16 counts (rounded to 1/65535), as int64."""
    v = np.asarray(values, dtype=float)
    if v.shape != (4,) or not np.isfinite(v).all():
        raise ValueError(f"need four finite set-points, got {values!r}")
    return np.round(np.clip(v, 0.0, 1.0) * SETPOINT_FULL_SCALE).astype(np.int64)


def pack_setpoints(values) -> bytes:
    """Four set-points in [0, 1] -> the SETPOINTS payload."""
    return struct.pack("<4H", *setpoint_counts(values))


def unpack_setpoints(payload: bytes) -> np.ndarray:
    return np.array(struct.unpack("<4H", payload), dtype=float) / SETPOINT_FULL_SCALE


@dataclass(frozen=True)
class Status:
    setpoints: np.ndarray       # applied now, [0, 1] x 4
    faults: int
    rejected: int

    @property
    def watchdog_vented(self) -> bool:
        return bool(self.faults & FAULT_WATCHDOG)

    @property
    def vented(self) -> bool:
        return bool(self.faults & FAULT_VENTED)

    @property
    def clamped(self) -> bool:
        """A set-point of the last SETPOINTS (or a new lower limit) was clamped by the board."""
        return bool(self.faults & FAULT_CLAMPED)

    @property
    def limit_refused(self) -> bool:
        return bool(self.faults & FAULT_LIMIT_REFUSED)


def limit_accepted(requested: int, ceiling: int = LIMIT_CEILING) -> bool:
    """Whether ``SET_LIMIT requested`` is taken: ``LIMIT_MIN <= requested <= ceiling``."""
    return LIMIT_MIN <= int(requested) <= ceiling


def clamp_setpoints(raw, limit: int) -> tuple[np.ndarray, bool]:
    """Raw uint16 set-points clamped to ``limit``, and whether any was above it (the firmware's
    rule: ``protocol.c``'s ``clamp_setpoints``)."""
    raw = np.asarray(raw, dtype=np.int64)
    return np.minimum(raw, int(limit)), bool((raw > int(limit)).any())


def pack_limit(fraction: float) -> bytes:
    """A limit in (0, 1] of full scale -> the SET_LIMIT payload (rounded to 1/65535)."""
    if not (np.isfinite(fraction) and 0.0 < fraction <= 1.0):
        raise ValueError(f"the set-point limit is a fraction of full scale in (0, 1], got {fraction!r}")
    return struct.pack("<H", int(round(fraction * SETPOINT_FULL_SCALE)))


def unpack_limit(payload: bytes) -> int:
    return struct.unpack("<H", payload)[0]


def pack_status(setpoints, faults: int, rejected: int) -> bytes:
    return pack_setpoints(setpoints) + struct.pack("<BH", faults & 0xFF, rejected & 0xFFFF)


def unpack_status(payload: bytes) -> Status:
    faults, rejected = struct.unpack("<BH", payload[8:])
    return Status(unpack_setpoints(payload[:8]), faults, rejected)


@dataclass(frozen=True)
class Hello:
    version: tuple
    chambers: int
    watchdog_ms: int
    limit: int = LIMIT_CEILING          # the set-point limit in force, uint16

    @property
    def limit_fraction(self) -> float:
        return self.limit / SETPOINT_FULL_SCALE


def pack_hello(version=(1, 1, 0), chambers: int = 4, watchdog_ms: int = 250,
               limit: int = LIMIT_CEILING) -> bytes:
    return struct.pack("<BBBBHH", *version, chambers, watchdog_ms, limit)


def unpack_hello(payload: bytes) -> Hello:
    major, minor, patch, chambers, watchdog, limit = struct.unpack("<BBBBHH", payload)
    return Hello((major, minor, patch), chambers, watchdog, limit)
