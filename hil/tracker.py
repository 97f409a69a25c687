"""Tracker sources: the end position (mm) with its capture time and frame number, or no data.

Every source has ``read() -> TrackerSample``: the newest frame that arrived
since the last ``read``, or a sample with ``valid=False`` when none did, or
the newest was occluded; and ``wait(timeout)``, which blocks until a frame
may be readable (or ``timeout`` s pass). A position is never handed out twice.
A source that queues its frames (:class:`UdpTracker`) also has
``read_all() -> list[TrackerSample]``: every frame since the last read, oldest
first, so that the rig can pick a frame by its capture time rather than take
whichever was newest when it looked (:mod:`softctl.hil.rig`).

**Capture time.** Each sample carries ``capture_time``: when the frame was
captured, in seconds of *this process's* monotonic clock
(``time.monotonic()``), so that :class:`~softctl.hil.rig.RigPlant` can tell
a frame captured after an action was sent from one that predates it. The
sender's own clock (``timestamp``) has its own offset and drift; it is never
read as this clock, only through :class:`CaptureClock`.

- UDP: the kernel's receive timestamp (``SO_TIMESTAMPNS`` on Linux, mapped
  from the real-time clock to the monotonic one; where the kernel gives
  none, the time the datagram is read), minus the tracker's fixed
  capture-to-delivery latency (``?latency_ms=`` in the URL), minus whatever
  delayed this frame beyond it, which :class:`CaptureClock` measures from
  the sender's stamps. The default latency, 1 ms, bounds a datagram's way
  from the streamer's capture to this socket on loopback or a quiet LAN
  (measured here: up to 0.55 ms on a loaded 2-core machine); declare your
  tracker's own (Vicon's is several ms) where it is larger. Why the stamps
  matter: a streamer (or a network) that stalls delivers a frame late, and a
  frame timed by its arrival alone then seems captured later than it was:
  in a CI run a 10 Hz tracker's frame, delivered some 40 ms late, was taken
  for the response to an action sent 2 ms after its capture.
- Vicon: the time the frame is read minus DataStream's own latency estimate
  (``GetLatencyTotal``) where the client exposes it.
- Simulated: the monotonic clock when read (no latency).

Sources: :class:`UdpTracker` (any streamer that sends the datagram below),
:class:`ViconTracker` (Vicon DataStream through the optional
``pyvicon-datastream`` package: ``pip install "softctl[vicon]"``) and
:class:`SimulatedTracker` (reads a simulated plant in the same process).

UDP datagram, format v1 (little-endian, 29 bytes, unauthenticated)::

    offset size  field
    0      4     magic b"STRK"
    4      4     frame number, uint32, increasing (wraps at 2^32)
    8      8     timestamp, float64, seconds (the sender's clock)
    16     4     x, float32, mm
    20     4     y, float32, mm
    24     4     z, float32, mm (0 when planar)
    28     1     flags, uint8: bit 0 = occluded (no position this frame)

Format v2 (45 bytes, authenticated): the same 29 bytes with the magic
b"STR2", then a 16-byte tag, the first 16 bytes of HMAC-SHA256 over those 29
bytes with a key shared by the streamer and the loop. :func:`pack_datagram`
makes either (``key=`` for v2).

**Who may speak** (:class:`UdpTracker`, ``udp://HOST:PORT?from=ADDR[:PORT]&key_env=NAME``):

- ``from=`` (repeatable): only datagrams from these senders are read; a port
  left out admits any port of that address. Without ``from=``, any sender is
  read, which the tracker allows only when it binds to loopback (only this
  machine's processes reach it): binding to all interfaces (``0.0.0.0``)
  without ``from=`` is refused.
- ``key_env=NAME``: the key is the environment variable ``NAME``'s value
  (UTF-8, at least 16 bytes); only v2 datagrams whose tag verifies are read;
  v1 datagrams are refused. Without a key, v1 and v2 are both read and a v2
  tag is not checked.
- Everything refused is counted by reason (:attr:`UdpTracker.rejected`):
  ``sender``, ``malformed``, ``unauthenticated`` (v1 where a key is set),
  ``tag`` (a v2 tag that does not verify), ``out of order``, ``jump``.

**Frame numbers** follow one rule (:class:`FrameOrder`): a frame is *in
order* when it is 1 to ``limit`` frames after the last accepted one,
counted modulo 2^32 (so the wrap from 2^32 - 1 to 0 is in order), where
``limit`` is what the stream's measured rate allows since then plus
``max_ahead_s`` (10 s) of frames. Any other frame (a repeat, an older one, a
jump ahead) is refused and never becomes the reference for order, unless it
begins a *new stream*: the next frame follows it in order (a restarted
streamer, whose numbers begin again), or the old stream has been silent for
``restart_gap_s`` (0.5 s). A new stream is counted (``n_restarts``) and
reported with its first accepted frame (``TrackerSample.event``), which the
rig's log records; the frame that announced it is one dropout.
"""

from __future__ import annotations

import collections
import hashlib
import hmac
import ipaddress
import math
import os
import select
import socket
import struct
import sys
import time
from dataclasses import dataclass, replace
from urllib.parse import parse_qs, urlparse

import numpy as np

from .._optional import require

__all__ = ["TrackerSample", "CaptureClock", "UdpTracker", "ViconTracker", "SimulatedTracker", "open_tracker",
           "pack_datagram", "DATAGRAM", "FrameOrder", "key_from_env"]

DATAGRAM = struct.Struct("<4sIdfffB")
MAGIC, MAGIC_V2 = b"STRK", b"STR2"
TAG_BYTES = 16                  # HMAC-SHA256 truncated to 128 bits (RFC 2104's minimum is half of 256)
MIN_KEY_BYTES = 16
OCCLUDED = 0x01
DEFAULT_LATENCY = 0.001     # s, capture to delivery (module docstring)


@dataclass(frozen=True)
class TrackerSample:
    position: np.ndarray       # (2,) mm; NaN when not valid
    timestamp: float           # s, the tracker's own clock (only read through CaptureClock)
    frame: int                 # -1 when no frame arrived
    valid: bool
    reason: str = ""           # why not valid: "no data", "occluded"
    capture_time: float = math.nan   # s, this process's monotonic clock; NaN: unknown
    event: str = ""            # what the source noticed with this frame (a new stream), for the log

    @property
    def is_frame(self) -> bool:
        """A frame arrived (valid or occluded), as opposed to no data at all."""
        return self.frame >= 0


def _no_data(reason: str, frame: int = -1, timestamp: float = math.nan,
             capture_time: float = math.nan, event: str = "") -> TrackerSample:
    return TrackerSample(np.full(2, np.nan), timestamp, frame, False, reason, capture_time, event)


# Linux's SO_TIMESTAMPNS / SCM_TIMESTAMPNS (asm-generic/socket.h: 35 on x86 and
# arm); the socket module does not export them. struct timespec: two int64s.
_SO_TIMESTAMPNS = 35 if sys.platform.startswith("linux") else None
_TIMESPEC = struct.Struct("=qq")


def _realtime_to_monotonic() -> float:
    """Seconds to add to a real-time (``time.time``) stamp to put it on the monotonic clock."""
    return time.monotonic() - time.time()


def pack_datagram(frame: int, timestamp: float, x: float, y: float, occluded: bool = False,
                  key: bytes | None = None) -> bytes:
    """The datagram of the module docstring: v1, or v2 signed with ``key``."""
    body = DATAGRAM.pack(MAGIC if key is None else MAGIC_V2, frame & 0xFFFFFFFF, timestamp, x, y, 0.0,
                         OCCLUDED if occluded else 0)
    return body if key is None else body + _tag(key, body)


def _tag(key: bytes, body: bytes) -> bytes:
    return hmac.new(key, body, hashlib.sha256).digest()[:TAG_BYTES]


def key_from_env(name: str) -> bytes:
    """The shared key in the environment variable ``name`` (UTF-8), checked for length."""
    value = os.environ.get(name)
    if not value:
        raise ValueError(f"key_env={name}: the environment variable {name} is not set")
    key = value.encode()
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(f"key_env={name}: the key must be at least {MIN_KEY_BYTES} bytes, got {len(key)}")
    return key


class FrameOrder:
    """The frame-number rule of the module docstring, for one source.

    ``check(frame, now)`` -> ``(accepted, reason)``: ``reason`` is ``""`` for a frame
    in order, ``"restart"`` for the first accepted frame of a new stream, else why the
    frame is refused (``"out of order"``, ``"jump"``). ``now`` is the receive time, s.
    """

    WRAP = 1 << 32

    def __init__(self, *, max_rate_hz: float = 2000.0, max_ahead_s: float = 10.0,
                 restart_gap_s: float = 0.5):
        if not (max_rate_hz > 0 and max_ahead_s > 0 and restart_gap_s > 0):
            raise ValueError("max_rate_hz, max_ahead_s and restart_gap_s must be > 0")
        self.max_rate_hz, self.max_ahead_s, self.restart_gap_s = max_rate_hz, max_ahead_s, restart_gap_s
        self.last: int | None = None
        self.last_time = 0.0
        self._rates: collections.deque = collections.deque(maxlen=32)  # frames/s between accepted frames
        self._candidate: tuple[int, float] | None = None
        self.n_restarts = 0

    @property
    def rate(self) -> float:
        """The stream's measured frame rate (frames/s; the median of the last 32 accepted
        steps), or ``max_rate_hz`` until it has been measured."""
        return float(sorted(self._rates)[len(self._rates) // 2]) if len(self._rates) >= 3 else self.max_rate_hz

    def _limit(self, since: float) -> int:
        return max(1, math.ceil(min(self.rate, self.max_rate_hz) * (max(0.0, since) + self.max_ahead_s)))

    def _ahead(self, frame: int, of: int) -> int:
        return (frame - of) % self.WRAP

    def check(self, frame: int, now: float) -> tuple[bool, str]:
        if self.last is None:
            self._accept(frame, now, first=True)
            return True, ""
        step = self._ahead(frame, self.last)
        if 0 < step <= self._limit(now - self.last_time):
            self._accept(frame, now)
            return True, ""
        new_stream = now - self.last_time >= self.restart_gap_s
        if not new_stream and self._candidate is not None:
            first, seen = self._candidate
            new_stream = 0 < self._ahead(frame, first) <= self._limit(now - seen)
        if new_stream:
            self.n_restarts += 1
            self._accept(frame, now, first=True)
            return True, "restart"
        self._candidate = (frame, now)
        return False, "jump" if 0 < step < self.WRAP // 2 else "out of order"

    def _accept(self, frame: int, now: float, first: bool = False) -> None:
        if first:
            self._rates.clear()
        elif now > self.last_time and self.last is not None:
            self._rates.append(self._ahead(frame, self.last) / (now - self.last_time))
        self.last, self.last_time, self._candidate = frame, now, None


class CaptureClock:
    """The capture instants of one sender's frames on this process's monotonic clock.

    A frame that arrives at ``r`` (s, this clock, the declared fixed latency already
    subtracted) was captured at ``r - j``, ``j >= 0`` being whatever delayed this frame
    beyond that latency (the streamer's or the network's stall). Its stamp ``tau`` is the
    capture on the sender's clock: an unknown offset, a rate off this clock's by a drift of
    at most ``max_drift``. So ``e = r - tau`` is the offset plus ``j``, and its minimum
    over the last ``window`` s is the offset plus the smallest delay in that window, near
    zero: some frame in any second comes through unhindered. This is the minimum-delay
    rule of network clock synchronisation (NTP's clock filter)::

        capture = tau + min(e over the last window s)  =  r - (e - min e)

    never later than ``r`` (the arrival-only estimate), earlier by the frame's measured
    delay ``e - min e``.

    The stamps are used only while they keep pace with this clock; otherwise a frame is
    timed by its arrival, ``r``:

    - *learning*: for ``window`` s after the first frame, and after every reset. At its
      end the minima of ``e`` over its two halves must agree to within ``tolerance`` plus
      the drift over the window (stamps that stand still, or count frames, do not);
      else it begins again.
    - *trusted*, until either (a) the window's minimum rises above the lowest it has been
      by more than ``tolerance`` plus ``max_drift`` times the time since (stamps that
      slow down or stop), or (b) every frame for ``max_delay`` s seems delayed by more
      than ``tolerance`` (a clock stepped back: a stall delays the frames it holds up, not
      the ones after it). Either resets the clock. So a sender's clock stepped back costs
      at most ``max_delay`` s of frames timed too early (dropouts "stale", never a stale
      frame taken for fresh); one stepped forward costs nothing; stamps that run fast
      (milliseconds for seconds) make every frame the window's minimum: arrival timing.

    ``reset()`` forgets the stamps; :class:`UdpTracker` calls it on a new stream.
    """

    def __init__(self, *, window: float = 1.0, tolerance: float = 0.005, max_drift: float = 1e-3,
                 max_delay: float = 0.25):
        if not (window > 0 and tolerance >= 0 and max_drift >= 0 and max_delay > 0):
            raise ValueError("window and max_delay must be > 0 s, tolerance and max_drift >= 0")
        self.window, self.tolerance, self.max_drift, self.max_delay = window, tolerance, max_drift, max_delay
        self._minima: collections.deque = collections.deque()   # (r, e), e increasing: the minimum first
        self.n_resets = 0           # resets after the first learning (learning that failed included)
        self.n_delayed = 0          # frames timed earlier than their arrival by more than ``tolerance``
        self.max_delay_seen = 0.0   # s, the largest delay measured
        self.reset()

    def reset(self) -> None:
        """Forget the stamps (a new stream, or stamps that stopped keeping pace)."""
        self._minima.clear()
        self._since = math.nan                  # r of the first frame of this learning
        self._halves = [math.inf, math.inf]     # learning: the minima of e over its two halves
        self._low = self._low_at = math.nan     # trusted: the lowest window minimum, and when
        self._delayed_since = math.nan          # trusted: r of the first of the frames delayed in a row

    @property
    def trusted(self) -> bool:
        """The stamps time the frames (learned and keeping pace)."""
        return not math.isnan(self._low)

    def capture(self, stamp: float, arrival: float) -> float:
        """The capture instant (s, this clock) of a frame stamped ``stamp`` (the sender's
        clock, s) that arrived at ``arrival`` (this clock, s, fixed latency subtracted)."""
        if not math.isfinite(stamp):
            return arrival
        e = arrival - stamp
        minima = self._minima
        while minima and minima[-1][1] >= e:
            minima.pop()
        minima.append((arrival, e))
        while minima[0][0] < arrival - self.window:
            minima.popleft()
        lowest = minima[0][1]
        if not self.trusted:
            if math.isnan(self._since):
                self._since = arrival
            elapsed = arrival - self._since
            if elapsed < self.window:
                half = int(elapsed >= self.window / 2)
                self._halves[half] = min(self._halves[half], e)
                return arrival
            if abs(self._halves[1] - self._halves[0]) > self.tolerance + self.max_drift * self.window:
                return self._relearn(stamp, arrival)
            self._low, self._low_at = lowest, arrival
        if lowest < self._low:
            self._low, self._low_at = lowest, arrival
        delay = e - lowest
        held = delay > self.tolerance
        if not held:
            self._delayed_since = math.nan
        elif math.isnan(self._delayed_since):
            self._delayed_since = arrival
        if lowest - self._low > self.tolerance + self.max_drift * (arrival - self._low_at) or \
                arrival - self._delayed_since > self.max_delay:
            return self._relearn(stamp, arrival)
        self.n_delayed += held
        self.max_delay_seen = max(self.max_delay_seen, delay)
        return arrival - delay

    def _relearn(self, stamp: float, arrival: float) -> float:
        """Reset; this frame is the first of the new learning (timed by its arrival)."""
        self.n_resets += 1
        self.reset()
        return self.capture(stamp, arrival)


def _sender(text: str) -> tuple[str, int | None]:
    """``ADDR[:PORT]`` -> (IP address, port or None); a host name is resolved once."""
    host, _, port = text.rpartition(":") if text.count(":") == 1 else (text, "", "")
    host = host or text
    try:
        address = str(ipaddress.ip_address(host))
    except ValueError:
        try:
            address = socket.gethostbyname(host)
        except OSError:
            raise ValueError(f"from={text}: {host!r} is neither an IP address nor a known host") from None
    if port and not (port.isdigit() and 0 < int(port) < 65536):
        raise ValueError(f"from={text}: the port must be 1..65535")
    return address, int(port) if port else None


class UdpTracker:
    """Listens on ``udp://host:port`` for the datagrams of the module docstring.

    Everything refused is counted in :attr:`rejected` by reason (the module
    docstring lists them) and never reaches the loop.

    Parameters
    ----------
    host, port
        Where to listen. Loopback admits any local sender; any other address needs
        ``senders``.
    latency : float
        The tracker's fixed capture-to-delivery latency, s, subtracted from the receive
        time; :attr:`clock` (a :class:`CaptureClock`) subtracts each frame's delay beyond it.
    senders : list of str, optional
        Who may speak, each ``ADDR`` or ``ADDR:PORT`` (the URL's ``from=``); the rest are
        refused.
    key : bytes, optional
        The v2 key (the URL's ``key_env=``): only v2 datagrams with a valid tag are read.
    order : FrameOrder, optional
        The frame-number rule's limits.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, latency: float = DEFAULT_LATENCY,
                 senders=None, key: bytes | None = None, order: FrameOrder | None = None):
        if not (math.isfinite(latency) and latency >= 0):
            raise ValueError(f"tracker latency must be >= 0 s, got {latency}")
        self.senders = [_sender(x) if isinstance(x, str) else (str(x[0]), x[1]) for x in (senders or [])]
        if not self.senders and not _is_loopback(host):
            raise ValueError(f"udp://{host or '0.0.0.0'}:{port} would read datagrams from any host on the "
                             "network: name the tracker's address with ?from=ADDR[:PORT] "
                             "(or listen on 127.0.0.1)")
        if key is not None and len(key) < MIN_KEY_BYTES:
            raise ValueError(f"the tracker key must be at least {MIN_KEY_BYTES} bytes")
        self.key = key
        self.order = order or FrameOrder()
        self.clock = CaptureClock()
        self.rejected: collections.Counter = collections.Counter()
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
        self.n_frames = 0

    @property
    def n_malformed(self) -> int:
        return self.rejected["malformed"]

    @property
    def n_out_of_order(self) -> int:
        return self.rejected["out of order"] + self.rejected["jump"]

    @property
    def n_restarts(self) -> int:
        return self.order.n_restarts

    def _receive(self):
        """(datagram, sender address, receive time on the monotonic clock), or None when
        nothing is waiting."""
        try:
            if not self.kernel_timestamps:
                data, sender = self._sock.recvfrom(64)
                return data, sender, time.monotonic()
            data, ancillary, _, sender = self._sock.recvmsg(64, socket.CMSG_SPACE(_TIMESPEC.size))
        except BlockingIOError:
            return None
        for level, kind, payload in ancillary:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
                sec, nsec = _TIMESPEC.unpack_from(payload)
                return data, sender, sec + nsec * 1e-9 + _realtime_to_monotonic()
        return data, sender, time.monotonic()

    def _admitted(self, sender) -> bool:
        return not self.senders or any(sender[0] == host and port in (None, sender[1])
                                       for host, port in self.senders)

    def _body(self, data: bytes) -> bytes | None:
        """The 29 bytes to read, or None (counted) for a datagram this source must refuse."""
        if len(data) == DATAGRAM.size and data[:4] == MAGIC:
            if self.key is not None:
                self.rejected["unauthenticated"] += 1
                return None
            return data
        if len(data) == DATAGRAM.size + TAG_BYTES and data[:4] == MAGIC_V2:
            body = data[:DATAGRAM.size]
            if self.key is not None and not hmac.compare_digest(_tag(self.key, body), data[DATAGRAM.size:]):
                self.rejected["tag"] += 1
                return None
            return body
        self.rejected["malformed"] += 1
        return None

    def read_all(self) -> list[TrackerSample]:
        """Every frame received since the last read, oldest first (occluded ones as invalid
        samples); the refused ones counted in :attr:`rejected`. Empty when none came."""
        frames: list[TrackerSample] = []
        while True:
            received = self._receive()
            if received is None:
                return frames
            data, sender, received_at = received
            if not self._admitted(sender):
                self.rejected["sender"] += 1
                continue
            body = self._body(data)
            if body is None:
                continue
            _, frame, stamp, x, y, _z, flags = DATAGRAM.unpack(body)
            accepted, reason = self.order.check(frame, received_at)
            if not accepted:
                self.rejected[reason] += 1
                continue
            event = ""
            if reason == "restart":
                event = f"new stream at frame {frame} (restart {self.order.n_restarts})"
                self.clock.reset()              # a restarted streamer may have restarted its clock
            self.n_frames += 1
            captured = self.clock.capture(stamp, received_at - self.latency)
            if flags & OCCLUDED or not (math.isfinite(x) and math.isfinite(y)):
                frames.append(_no_data("occluded", frame, stamp, captured, event))
            else:
                frames.append(TrackerSample(np.array([x, y], dtype=float), stamp, frame, True, "",
                                            captured, event))

    def read(self) -> TrackerSample:
        """The newest frame since the last read (:meth:`read_all`'s last), or no data; a new
        stream's event is carried by the sample returned."""
        frames = self.read_all()
        if not frames:
            return _no_data("no data")
        event = next((f.event for f in frames if f.event), "")
        return replace(frames[-1], event=event) if event else frames[-1]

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


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host or "0.0.0.0").is_loopback
    except ValueError:
        return host == "localhost"


def open_tracker(url: str):
    """``udp://host:port[?latency_ms=L&from=ADDR[:PORT]&key_env=NAME]`` -> :class:`UdpTracker`;
    ``vicon://host/subject[/segment]`` -> :class:`ViconTracker`."""
    parsed = urlparse(url)
    if parsed.scheme == "udp":
        query = parse_qs(parsed.query)
        unknown = set(query) - {"latency_ms", "from", "key_env"}
        if unknown:
            raise ValueError(f"unknown option(s) {sorted(unknown)} in tracker URL {url!r}: "
                             "udp://host:port takes ?latency_ms=, from= and key_env=")
        try:
            latency = float(query.get("latency_ms", [DEFAULT_LATENCY * 1e3])[-1]) / 1e3
        except ValueError:
            raise ValueError(f"latency_ms in {url!r} must be a number of milliseconds") from None
        key = key_from_env(query["key_env"][-1]) if "key_env" in query else None
        host = parsed.hostname if parsed.hostname is not None else "127.0.0.1"
        return UdpTracker(host, parsed.port or 0, latency=latency, senders=query.get("from"), key=key)
    if parsed.scheme == "vicon":
        parts = [x for x in parsed.path.split("/") if x]
        if not parts:
            raise ValueError("vicon://host/subject[/segment]: name the subject")
        return ViconTracker(parsed.netloc, *parts[:2])
    raise ValueError(f"unknown tracker URL {url!r}: use udp://host:port or vicon://host/subject")
