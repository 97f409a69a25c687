"""Tracker sources: the end position (mm) with its capture time and frame number, or no data.

Every source has ``read() -> TrackerSample``: the newest frame that arrived
since the last ``read``, or a sample with ``valid=False`` when none did, or
the newest was occluded; and ``wait(timeout)``, which blocks until a frame
may be readable (or ``timeout`` s pass). A position is never handed out twice.

**Capture time.** Each sample carries ``capture_time``: when the frame was
captured, in seconds of *this process's* monotonic clock
(``time.monotonic()``), so that :class:`~softctl.hil.rig.RigPlant` can tell
a frame captured after an action was sent from one that predates it. The
sender's own clock (``timestamp``) and frame number are kept alongside but
never used for timing: the tracker's clock has its own offset and drift.

- UDP: the kernel's receive timestamp (``SO_TIMESTAMPNS`` on Linux, mapped
  from the real-time clock to the monotonic one), minus the tracker's
  capture-to-delivery latency (``?latency_ms=`` in the URL). The default,
  1 ms, bounds a datagram's way from the streamer's capture to this
  socket on loopback or a quiet LAN (measured here: up to 0.55 ms on a
  loaded 2-core machine), so that a frame captured just before an action
  went out but delivered just after is not taken for its response; declare
  your tracker's own latency (Vicon's is several ms) where it is larger.
  Where the kernel gives no timestamp, the time the datagram is read.
- Vicon: the time the frame is read minus DataStream's own latency estimate
  (``GetLatencyTotal``) where the client exposes it.
- Simulated: the monotonic clock when read (no latency).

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
import select
import socket
import struct
import sys
import time
from dataclasses import dataclass
from urllib.parse import parse_qs, urlparse

import numpy as np

from .._optional import require

__all__ = ["TrackerSample", "UdpTracker", "ViconTracker", "SimulatedTracker", "open_tracker",
           "pack_datagram", "DATAGRAM"]

DATAGRAM = struct.Struct("<4sIdfffB")
MAGIC = b"STRK"
OCCLUDED = 0x01
DEFAULT_LATENCY = 0.001     # s, capture to delivery (module docstring)


@dataclass(frozen=True)
class TrackerSample:
    position: np.ndarray       # (2,) mm; NaN when not valid
    timestamp: float           # s, the tracker's own clock (kept, never used for timing)
    frame: int                 # -1 when no frame arrived
    valid: bool
    reason: str = ""           # why not valid: "no data", "occluded"
    capture_time: float = math.nan   # s, this process's monotonic clock; NaN: unknown

    @property
    def is_frame(self) -> bool:
        """A frame arrived (valid or occluded), as opposed to no data at all."""
        return self.frame >= 0


def _no_data(reason: str, frame: int = -1, timestamp: float = math.nan,
             capture_time: float = math.nan) -> TrackerSample:
    return TrackerSample(np.full(2, np.nan), timestamp, frame, False, reason, capture_time)


# Linux's SO_TIMESTAMPNS / SCM_TIMESTAMPNS (asm-generic/socket.h: 35 on x86 and
# arm); the socket module does not export them. struct timespec: two int64s.
_SO_TIMESTAMPNS = 35 if sys.platform.startswith("linux") else None
_TIMESPEC = struct.Struct("=qq")


def _realtime_to_monotonic() -> float:
    """Seconds to add to a real-time (``time.time``) stamp to put it on the monotonic clock."""
    return time.monotonic() - time.time()


def pack_datagram(frame: int, timestamp: float, x: float, y: float, occluded: bool = False) -> bytes:
    return DATAGRAM.pack(MAGIC, frame & 0xFFFFFFFF, timestamp, x, y, 0.0, OCCLUDED if occluded else 0)


class UdpTracker:
    """Listens on ``udp://host:port`` for the datagram of the module docstring.

    Datagrams of the wrong size or magic are counted (``n_malformed``) and
    dropped, as are frames older than the newest seen (``n_out_of_order``).
    ``latency`` (s) is the tracker's capture-to-delivery latency, subtracted
    from the receive time to give ``capture_time``.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, latency: float = DEFAULT_LATENCY):
        if not (math.isfinite(latency) and latency >= 0):
            raise ValueError(f"tracker latency must be >= 0 s, got {latency}")
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, port))
        self._sock.setblocking(False)
        self.kernel_timestamps = False
        if _SO_TIMESTAMPNS is not None:
            try:
                self._sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self.kernel_timestamps = True
            except OSError:
                pass
        self.address = self._sock.getsockname()
        self.latency = float(latency)
        self._last_frame = -1
        self.n_frames = self.n_malformed = self.n_out_of_order = 0

    def _receive(self):
        """(datagram, receive time on the monotonic clock), or None when nothing is waiting."""
        try:
            if not self.kernel_timestamps:
                return self._sock.recv(64), time.monotonic()
            data, ancillary, _, _ = self._sock.recvmsg(64, socket.CMSG_SPACE(_TIMESPEC.size))
        except BlockingIOError:
            return None
        for level, kind, payload in ancillary:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
                sec, nsec = _TIMESPEC.unpack_from(payload)
                return data, sec + nsec * 1e-9 + _realtime_to_monotonic()
        return data, time.monotonic()

    def read(self) -> TrackerSample:
        newest = None
        while True:
            received = self._receive()
            if received is None:
                break
            data, received_at = received
            if len(data) != DATAGRAM.size or data[:4] != MAGIC:
                self.n_malformed += 1
                continue
            _, frame, stamp, x, y, _z, flags = DATAGRAM.unpack(data)
            if frame <= self._last_frame:
                self.n_out_of_order += 1
                continue
            self._last_frame = frame
            self.n_frames += 1
            newest = (frame, stamp, x, y, flags, received_at - self.latency)
        if newest is None:
            return _no_data("no data")
        frame, stamp, x, y, flags, captured = newest
        if flags & OCCLUDED or not (math.isfinite(x) and math.isfinite(y)):
            return _no_data("occluded", frame, stamp, captured)
        return TrackerSample(np.array([x, y], dtype=float), stamp, frame, True, "", captured)

    def wait(self, timeout: float) -> None:
        """Block until a datagram is readable or ``timeout`` s have passed."""
        select.select([self._sock], [], [], max(0.0, timeout))

    def close(self) -> None:
        self._sock.close()


class ViconTracker:
    """Vicon DataStream (``pyvicon-datastream``): the segment's translation, mm, x and y.

    Needs the optional package; the rig's Vicon PC at ``host`` (default port 801).
    """

    def __init__(self, host: str, subject: str, segment: str | None = None):
        pv = require("pyvicon_datastream")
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

    def _latency(self) -> float:
        """DataStream's estimate of capture-to-now latency, s (0 where the client lacks it)."""
        get = getattr(self._client, "get_latency_total", None)
        try:
            value = float(get()) if get else 0.0
        except Exception:       # an old client or no frame yet: no estimate
            value = 0.0
        return value if math.isfinite(value) and value >= 0 else 0.0

    def read(self) -> TrackerSample:
        if self._client.get_frame() != self._pv.Result.Success:
            return _no_data("no data")
        now = time.monotonic()
        frame = int(self._client.get_frame_number())
        if frame <= self._last_frame:
            return _no_data("no data")
        self._last_frame = frame
        captured = now - self._latency()
        t = self._client.get_segment_global_translation(self.subject, self.segment)
        if t is None or not np.isfinite(t).all() or np.allclose(t, 0):   # Vicon reports (0,0,0) when occluded
            return _no_data("occluded", frame, float(frame), captured)
        return TrackerSample(np.asarray(t[:2], dtype=float), float(frame), frame, True, "", captured)

    def wait(self, timeout: float) -> None:
        """ServerPush mode: ``get_frame`` itself waits for the next frame; poll briefly."""
        time.sleep(min(max(0.0, timeout), 0.0005))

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
        now = time.monotonic()
        return TrackerSample(s.copy(), now, self._frame, True, "", now)

    def wait(self, timeout: float) -> None:
        """A frame is always there."""

    def close(self) -> None:
        pass


def open_tracker(url: str):
    """``udp://host:port[?latency_ms=L]`` -> :class:`UdpTracker`;
    ``vicon://host/subject[/segment]`` -> :class:`ViconTracker`."""
    parsed = urlparse(url)
    if parsed.scheme == "udp":
        query = parse_qs(parsed.query)
        unknown = set(query) - {"latency_ms"}
        if unknown:
            raise ValueError(f"unknown option(s) {sorted(unknown)} in tracker URL {url!r}: "
                             "udp://host:port takes ?latency_ms=")
        try:
            latency = float(query.get("latency_ms", [DEFAULT_LATENCY * 1e3])[-1]) / 1e3
        except ValueError:
            raise ValueError(f"latency_ms in {url!r} must be a number of milliseconds") from None
        return UdpTracker(parsed.hostname or "127.0.0.1", parsed.port or 0, latency=latency)
    if parsed.scheme == "vicon":
        parts = [x for x in parsed.path.split("/") if x]
        if not parts:
            raise ValueError("vicon://host/subject[/segment]: name the subject")
        return ViconTracker(parsed.netloc, *parts[:2])
    raise ValueError(f"unknown tracker URL {url!r}: use udp://host:port or vicon://host/subject")
