"""Tracker sources: the end position (mm) with its timestamp and frame number, or no data.

Every source has ``read() -> TrackerSample``: the newest frame that arrived
since the last ``read``, or a sample with ``valid=False`` when none did, or
the newest was occluded. A stale position is never handed out as a fresh one.

Sources: :class:`UdpTracker` (any streamer that sends the datagram below),
:class:`ViconTracker` (Vicon DataStream through the optional
``pyvicon-datastream`` package: ``pip install "softctl[vicon]"``) and
:class:`SimulatedTracker` (reads a simulated plant in the same process).

UDP datagram (little-endian, 29 bytes)::

    offset size  field
    0      4     magic b"STRK"
    4      4     frame number, uint32, increasing
    8      8     timestamp, float64, seconds (the sender's clock)
    16     4     x, float32, mm
    20     4     y, float32, mm
    24     4     z, float32, mm (0 when planar)
    28     1     flags, uint8: bit 0 = occluded (no position this frame)
"""

from __future__ import annotations

import math
import socket
import struct
import time
from dataclasses import dataclass
from urllib.parse import urlparse

import numpy as np

__all__ = ["TrackerSample", "UdpTracker", "ViconTracker", "SimulatedTracker", "open_tracker",
           "pack_datagram", "DATAGRAM"]

DATAGRAM = struct.Struct("<4sIdfffB")
MAGIC = b"STRK"
OCCLUDED = 0x01


@dataclass(frozen=True)
class TrackerSample:
    position: np.ndarray       # (2,) mm; NaN when not valid
    timestamp: float           # s, the tracker's clock
    frame: int                 # -1 when no frame arrived
    valid: bool
    reason: str = ""           # why not valid: "no data", "occluded"


def _no_data(reason: str, frame: int = -1, timestamp: float = math.nan) -> TrackerSample:
    return TrackerSample(np.full(2, np.nan), timestamp, frame, False, reason)


def pack_datagram(frame: int, timestamp: float, x: float, y: float, occluded: bool = False) -> bytes:
    return DATAGRAM.pack(MAGIC, frame & 0xFFFFFFFF, timestamp, x, y, 0.0, OCCLUDED if occluded else 0)


class UdpTracker:
    """Listens on ``udp://host:port`` for the datagram of the module docstring.

    Datagrams of the wrong size or magic are counted (``n_malformed``) and
    dropped, as are frames older than the newest seen (``n_out_of_order``).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0):
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, port))
        self._sock.setblocking(False)
        self.address = self._sock.getsockname()
        self._last_frame = -1
        self.n_frames = self.n_malformed = self.n_out_of_order = 0

    def read(self) -> TrackerSample:
        newest = None
        while True:
            try:
                data = self._sock.recv(64)
            except BlockingIOError:
                break
            if len(data) != DATAGRAM.size or data[:4] != MAGIC:
                self.n_malformed += 1
                continue
            _, frame, stamp, x, y, _z, flags = DATAGRAM.unpack(data)
            if frame <= self._last_frame:
                self.n_out_of_order += 1
                continue
            self._last_frame = frame
            self.n_frames += 1
            newest = (frame, stamp, x, y, flags)
        if newest is None:
            return _no_data("no data")
        frame, stamp, x, y, flags = newest
        if flags & OCCLUDED or not (math.isfinite(x) and math.isfinite(y)):
            return _no_data("occluded", frame, stamp)
        return TrackerSample(np.array([x, y], dtype=float), stamp, frame, True)

    def close(self) -> None:
        self._sock.close()


class ViconTracker:
    """Vicon DataStream (``pyvicon-datastream``): the segment's translation, mm, x and y.

    Needs the optional package; the rig's Vicon PC at ``host`` (default port 801).
    """

    def __init__(self, host: str, subject: str, segment: str | None = None):
        try:
            import pyvicon_datastream as pv
        except ImportError as exc:
            raise ImportError("the Vicon tracker needs pyvicon-datastream: "
                              "pip install 'softctl[vicon]'") from exc
        self._pv = pv
        # the class is PyVicon in some releases, PyViconDatastream in others
        client_class = getattr(pv, "PyViconDatastream", None) or pv.PyVicon
        self._client = client_class()
        if self._client.connect(host) != pv.Result.Success:
            raise ConnectionError(f"cannot connect to the Vicon DataStream at {host}")
        self._client.enable_segment_data()
        self._client.set_stream_mode(pv.StreamMode.ServerPush)
        self.subject, self.segment = subject, segment or subject
        self._last_frame = -1

    def read(self) -> TrackerSample:
        if self._client.get_frame() != self._pv.Result.Success:
            return _no_data("no data")
        frame = int(self._client.get_frame_number())
        if frame <= self._last_frame:
            return _no_data("no data")
        self._last_frame = frame
        t = self._client.get_segment_global_translation(self.subject, self.segment)
        if t is None or not np.isfinite(t).all() or np.allclose(t, 0):   # Vicon reports (0,0,0) when occluded
            return _no_data("occluded", frame)
        return TrackerSample(np.asarray(t[:2], dtype=float), float(frame), frame, True)

    def close(self) -> None:
        self._client.disconnect()


class SimulatedTracker:
    """Reads ``plant``'s current measurement in the same process (no latency, no drops);
    the timestamp is the monotonic clock's."""

    def __init__(self, plant):
        self.plant, self._frame = plant, 0

    def read(self) -> TrackerSample:
        self._frame += 1
        s = self.plant.output_function(self.plant.state, self.plant._p).full().ravel()
        return TrackerSample(s.copy(), time.monotonic(), self._frame, True)

    def close(self) -> None:
        pass


def open_tracker(url: str):
    """``udp://host:port`` -> :class:`UdpTracker`; ``vicon://host/subject[/segment]`` -> :class:`ViconTracker`."""
    parsed = urlparse(url)
    if parsed.scheme == "udp":
        return UdpTracker(parsed.hostname or "127.0.0.1", parsed.port or 0)
    if parsed.scheme == "vicon":
        parts = [x for x in parsed.path.split("/") if x]
        if not parts:
            raise ValueError("vicon://host/subject[/segment]: name the subject")
        return ViconTracker(parsed.netloc, *parts[:2])
    raise ValueError(f"unknown tracker URL {url!r}: use udp://host:port or vicon://host/subject")
