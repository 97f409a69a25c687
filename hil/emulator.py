"""A rig emulator: the firmware's protocol on a pseudo-terminal or TCP port, a tracker on UDP.

    softctl hil emulate --serial pty --tracker udp://127.0.0.1:9000

It behaves as ``hil/firmware`` does -- the same frames, replies with the
command's sequence number, rejected bad frames counted, the 250 ms command
watchdog that vents, ``VENT`` -- with the simulated
:class:`~softctl.models.PneumaticManipulator` behind the valves: its physics
advance with the wall clock times ``time_scale`` (1 = real time; 10 = ten
simulated seconds per second, for fast tests), in steps of about
``physics_dt`` simulated seconds, each covering exactly the time since the
last. A new set-point takes effect at the instant its command is read from
the serial line (as the firmware applies it): the serial thread records the
instant and wakes the physics thread, which integrates the old set-points up
to that instant and the new ones from it (a zero-order hold, as real valves
see it), however late it wakes itself.

The tracker captures the end position every ``1 / tracker_rate`` simulated
seconds (100 Hz, Vicon's rate, by default), the first capture at a random,
seeded phase in ``[0, 1 / tracker_rate)``, so that tests meet every phase
between the tracker's clock and the loop's. The physics lands exactly on each
capture instant. Each frame goes out as a UDP datagram of
:mod:`softctl.hil.tracker` ``tracker_latency`` simulated seconds after its
capture (``tracker_latency / time_scale`` of the wall clock), stamped with the tracker's own clock:
``tracker_clock_offset + (1 + tracker_clock_drift) * time.monotonic()`` at
capture (offset in s, drift as a fraction; a real tracker's clock is not the
loop's). Tests map stamps back to capture instants with :meth:`capture_instant`.
Positions are in the tracker's frame: the manipulator's rest position is at
``tracker_origin`` (mm), as a motion-capture frame puts it anywhere.
The tracker's noise (``noise_std`` mm on each axis) is drawn once per capture
from a generator of its own, seeded by ``noise_seed`` (``seed`` if not
given): the ``k``-th capture's noise is row ``k - 1`` of
:func:`tracker_noise`, whatever the physics steps, the faults or the other
threads drew (the frame numbers count captures, dropped ones included, until
a ``tracker_restart_at``). So a second run with another ``noise_seed`` meets
the same phase with an independent draw of the noise. (Before, the plant's own
noise was drawn at every physics step: two runs of one seed drew nearly the
same noise, and AdapJ's spiral error repeated to within 1-6 %.)
The chamber set-points drive the model through the inverse of eq. 3.2,
``a = [a_I - a_II, a_III - a_IV]``, exact for commands built by eq. 3.2.

Fault injection (each a probability per frame, seeded): ``drop`` (a command
is lost: no reply), ``corrupt`` (one byte of a reply flipped: the driver must
reject it), ``tracker_drop`` (a tracker frame not sent), ``occlude`` (sent
flagged occluded), and ``latency`` (s, before each reply). Events at a
simulated instant: ``tracker_restart_at`` (s: the streamer restarts, its
frame numbers begin again at 0) and ``tracker_glitch`` ((s, mm): the frame
captured first at or after that instant reports x displaced by that much).

The tracker URL's ``key_env=NAME`` signs every datagram (format v2 of
:mod:`softctl.hil.tracker`) with the key in the environment variable ``NAME``.
"""

from __future__ import annotations

import collections
import os
import select
import socket
import threading
import time
import tty
from urllib.parse import parse_qs, urlparse

import numpy as np

from softctl.models.pneumatic import action_from_levels

from . import protocol as p
from .tracker import key_from_env, pack_datagram

__all__ = ["RigEmulator", "tracker_noise"]

FIRMWARE_VERSION = (1, 1, 0)
WATCHDOG_S = 0.250
TRACKER_NOISE_STREAM = 1        # the tracker noise's generator: default_rng([seed, this])


def tracker_noise(seed: int, captures: int, noise_std: float = 0.1) -> np.ndarray:
    """The noise of an emulator whose ``noise_seed`` is ``seed`` on its first ``captures``
    captures, mm: ``(captures, 2)``, row ``k - 1`` added to capture ``k`` (frame ``k`` of a
    stream that has not restarted)."""
    return _noise_generator(seed).normal(0.0, noise_std, (captures, 2))


def _noise_generator(seed: int) -> np.random.Generator:
    return np.random.default_rng([seed, TRACKER_NOISE_STREAM])


class RigEmulator:
    """See the module docstring. ``start()`` runs it in background threads; ``stop()`` ends it."""

    def __init__(self, serial: str = "pty", tracker: str = "udp://127.0.0.1:9000", *, robot: int = 1,
                 physics_dt: float = 0.01, time_scale: float = 1.0, tracker_rate: float = 100.0,
                 noise_std: float = 0.1, tracker_latency: float = 0.0,
                 tracker_clock_offset: float = 0.0, tracker_clock_drift: float = 0.0,
                 tracker_origin=(0.0, 0.0),
                 drop: float = 0.0, corrupt: float = 0.0, tracker_drop: float = 0.0,
                 occlude: float = 0.0, latency: float = 0.0, seed: int = 0,
                 noise_seed: int | None = None,
                 tracker_restart_at: float | None = None, tracker_glitch=None,
                 setpoint_ceiling: int = p.LIMIT_CEILING, **plant_params):
        if not tracker_rate > 0 or not time_scale > 0 or not tracker_latency >= 0:
            raise ValueError("tracker_rate and time_scale must be > 0 and tracker_latency >= 0")
        from softctl.models import PneumaticManipulator

        # the plant's own measurement noise is off: the tracker adds its own, once per capture
        self.plant = PneumaticManipulator(robot, dt=physics_dt, noise_std=0.0, seed=seed,
                                          **plant_params)
        if not (np.isfinite(noise_std) and noise_std >= 0):
            raise ValueError(f"noise_std must be >= 0 mm, got {noise_std!r}")
        self.noise_std = float(noise_std)
        self.noise_seed = int(seed if noise_seed is None else noise_seed)
        self._noise = _noise_generator(self.noise_seed)
        self.plant.reset(seed=seed)
        self.time_scale = float(time_scale)
        self._frame_interval = 1.0 / tracker_rate        # simulated seconds between frames
        self.faults = {"drop": drop, "corrupt": corrupt, "tracker_drop": tracker_drop,
                       "occlude": occlude}
        self.latency = float(latency)
        self.tracker_latency = float(tracker_latency)
        self.clock_offset, self.clock_drift = float(tracker_clock_offset), float(tracker_clock_drift)
        self.tracker_origin = np.asarray(tracker_origin, dtype=float).reshape(2)
        self._rng = np.random.default_rng(seed)
        self.tracker_phase = float(self._rng.uniform(0.0, self._frame_interval))   # simulated s
        self._wake = threading.Event()                  # a command arrived: integrate up to now
        self._changes: list[tuple[float, np.ndarray]] = []  # (arrival, set-points) since the last step
        self._outbox: collections.deque = collections.deque()              # (due, datagram): the tracker's latency
        self._outbox_ready = threading.Condition()
        self._lock = threading.Lock()
        self.setpoints = np.zeros(4)
        self.flags = 0
        self.ceiling = int(setpoint_ceiling)          # the firmware's build ceiling (make CEILING=)
        self.limit = self.ceiling                     # the set-point limit in force
        self.reader = p.FrameReader()
        self.n_replies = self.n_dropped = self.n_corrupted = 0
        self.n_watchdog_vents = self.n_vent_commands = 0
        self.n_tracker_frames = self.n_tracker_dropped = 0
        self._last_command = time.monotonic()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        target = urlparse(tracker)
        if target.scheme != "udp":
            raise ValueError(f"the tracker stream goes to udp://host:port, got {tracker!r}")
        key_env = parse_qs(target.query).get("key_env")
        self._key = key_from_env(key_env[-1]) if key_env else None
        self.restart_at = None if tracker_restart_at is None else float(tracker_restart_at)
        self.glitch = None if tracker_glitch is None else (float(tracker_glitch[0]), float(tracker_glitch[1]))
        self._tracker_to = (target.hostname or "127.0.0.1", target.port or 9000)
        self._udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._open_serial(serial)

    # -- endpoints ------------------------------------------------------------------------
    def _open_serial(self, serial: str) -> None:
        self._server = self._conn = None
        if serial == "pty":
            self._master, slave = os.openpty()
            tty.setraw(slave)
            self._slave = slave                      # kept open so the pty stays up
            self.serial_address = os.ttyname(slave)
            self._read_fd = self._write_fd = self._master
        elif serial.startswith("tcp://"):
            target = urlparse(serial)
            self._server = socket.create_server((target.hostname or "127.0.0.1", target.port or 0))
            host, port = self._server.getsockname()[:2]
            self.serial_address = f"socket://{host}:{port}"
        else:
            raise ValueError(f"serial endpoint must be 'pty' or tcp://host:port, got {serial!r}")

    def _serial_io(self):
        """(readable fd or socket, write function), waiting for a TCP client if needed."""
        if self._server is None:
            return self._read_fd, lambda data: os.write(self._write_fd, data)
        if self._conn is None:
            ready, _, _ = select.select([self._server], [], [], 0.05)
            if not ready:
                return None, None
            self._conn, _ = self._server.accept()
            self._conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return self._conn, self._conn.sendall

    # -- the board ------------------------------------------------------------------------
    def _serial_loop(self) -> None:
        while not self._stop.is_set():
            source, write = self._serial_io()
            if source is None:
                continue
            ready, _, _ = select.select([source], [], [], 0.01)
            if not ready:
                continue
            try:
                data = os.read(source, 4096) if isinstance(source, int) else source.recv(4096)
            except OSError:
                data = b""
            if not data:
                if self._conn is not None:           # the client went away: wait for the next
                    self._conn.close()
                    self._conn = None
                continue
            before = self.reader.n_rejected
            frames = self.reader.feed(data)
            if self.reader.n_rejected > before:
                with self._lock:
                    self.flags |= p.FAULT_BAD_FRAME
            for frame in frames:
                reply = self._handle(frame)
                if reply is None:
                    continue
                if self.latency > 0:
                    time.sleep(self.latency)
                if self._rng.random() < self.faults["corrupt"]:
                    damaged = bytearray(reply)
                    i = int(self._rng.integers(0, len(damaged) - 1))
                    damaged[i] = (damaged[i] ^ 0x5A) or 0x01
                    reply = bytes(damaged)
                    self.n_corrupted += 1
                try:
                    write(reply)
                    self.n_replies += 1
                except OSError:
                    break

    def _handle(self, frame: p.Frame) -> bytes | None:
        if frame.type not in (p.HELLO, p.SETPOINTS, p.VENT, p.STATUS, p.SET_LIMIT):
            return None
        if self._rng.random() < self.faults["drop"]:
            self.n_dropped += 1
            return None
        with self._lock:
            self._last_command = time.monotonic()
            if frame.type == p.HELLO:
                return p.encode_frame(p.HELLO_REPLY, frame.seq,
                                      p.pack_hello(FIRMWARE_VERSION, 4, int(WATCHDOG_S * 1000), self.limit))
            if frame.type == p.SETPOINTS:
                # the firmware's clamp to its limit, then its 10-bit PWM: it applies s >> 6 << 6
                raw, clamped = p.clamp_setpoints(np.frombuffer(frame.payload, dtype="<u2"), self.limit)
                self.flags = self.flags | p.FAULT_CLAMPED if clamped else self.flags & ~p.FAULT_CLAMPED
                self._set(((raw >> 6) << 6) / p.SETPOINT_FULL_SCALE, self._last_command)
                self.flags &= ~(p.FAULT_WATCHDOG | p.FAULT_VENTED)
            elif frame.type == p.SET_LIMIT:
                requested = p.unpack_limit(frame.payload)
                if p.limit_accepted(requested, self.ceiling):
                    self.limit = requested
                    applied = np.round(self.setpoints * p.SETPOINT_FULL_SCALE)
                    raw, clamped = p.clamp_setpoints(applied, self.limit)
                    if clamped:                       # a lower limit applies now
                        self.flags |= p.FAULT_CLAMPED
                        self._set(((raw >> 6) << 6) / p.SETPOINT_FULL_SCALE, self._last_command)
                else:
                    self.flags |= p.FAULT_LIMIT_REFUSED
            elif frame.type == p.VENT:
                self._set(np.zeros(4), self._last_command)
                self.flags |= p.FAULT_VENTED
                self.n_vent_commands += 1
            reply = p.encode_frame(p.STATUS_REPLY, frame.seq,
                                   p.pack_status(self.setpoints, self.flags, self.reader.n_rejected))
            self.flags &= ~(p.FAULT_BAD_FRAME | p.FAULT_LIMIT_REFUSED)
            return reply

    def _set(self, setpoints: np.ndarray, at: float) -> None:
        """New set-points from the monotonic instant ``at`` (a command's arrival); under the lock."""
        self.setpoints = setpoints
        self._changes.append((at, setpoints.copy()))
        self._wake.set()

    # -- the manipulator and the tracker ---------------------------------------------------
    def tracker_clock(self, monotonic: float) -> float:
        """The tracker's own clock at a monotonic instant (what the datagrams are stamped with)."""
        return self.clock_offset + (1.0 + self.clock_drift) * monotonic

    def capture_instant(self, stamp: float) -> float:
        """The monotonic instant of a capture whose datagram is stamped ``stamp``."""
        return (stamp - self.clock_offset) / (1.0 + self.clock_drift)

    def _physics_loop(self) -> None:
        """Advance the model with the wall clock: each step covers the (scaled) time since the
        last, so a late wake-up of this thread is one longer step, not a distortion of time.
        A step ends early at the next tracker capture, or when a command arrives; it holds
        each set-point from its command's arrival."""
        nominal = self.plant.dt
        last = time.monotonic()
        sim_time, next_frame_at, frame = 0.0, self.tracker_phase, 0
        applied = np.zeros(4)
        while not self._stop.is_set():
            until = min(nominal, next_frame_at - sim_time) / self.time_scale
            self._wake.wait(max(0.0, last + until - time.monotonic()))
            self._wake.clear()
            now = time.monotonic()
            with self._lock:
                changes, self._changes = self._changes, []
            for arrival, setpoints in changes:     # the old set-points up to each arrival
                at = min(max(arrival, last), now)
                h = (at - last) * self.time_scale
                if h > 1e-6:
                    self._advance(applied, h)
                    sim_time += h
                    last = at
                applied = setpoints
            h = min(max((now - last) * self.time_scale, 1e-6), 10 * nominal)
            last = now
            s = self._advance(applied, h)
            sim_time += h
            with self._lock:
                if now - self._last_command > WATCHDOG_S and self.setpoints.any():
                    self._set(np.zeros(4), now)        # vented from now: the next step's change
                    self.flags |= p.FAULT_WATCHDOG
                    self.n_watchdog_vents += 1
            if sim_time + 1e-9 < next_frame_at:
                continue
            while next_frame_at <= sim_time + 1e-9:
                next_frame_at += self._frame_interval
            frame += 1
            noise = self._noise.normal(0.0, self.noise_std, 2)   # row frame - 1 of tracker_noise
            if self.restart_at is not None and sim_time >= self.restart_at:
                frame, self.restart_at = 0, None           # the streamer restarts: numbers begin again
            if self._rng.random() < self.faults["tracker_drop"]:
                self.n_tracker_dropped += 1
                continue
            occluded = self._rng.random() < self.faults["occlude"]
            x, y = s + self.tracker_origin + noise
            if self.glitch is not None and sim_time >= self.glitch[0]:
                x, self.glitch = x + self.glitch[1], None  # one frame, displaced
            datagram = pack_datagram(frame, self.tracker_clock(now), x, y, occluded, key=self._key)
            if self.tracker_latency > 0:
                with self._outbox_ready:
                    self._outbox.append((now + self.tracker_latency / self.time_scale, datagram))
                    self._outbox_ready.notify()
            else:
                self._udp.sendto(datagram, self._tracker_to)
            self.n_tracker_frames += 1

    def _advance(self, levels: np.ndarray, h: float) -> np.ndarray:
        """Hold the chamber set-points ``levels`` for ``h`` simulated s; the end position, mm."""
        self.plant.dt = h
        return self.plant.step(action_from_levels(levels))          # eq. 3.2's inverse

    def _tracker_sender(self) -> None:
        """Delivers each queued frame ``tracker_latency`` after its capture."""
        while not self._stop.is_set():
            with self._outbox_ready:
                if not self._outbox:
                    self._outbox_ready.wait(0.05)
                    continue
                due, datagram = self._outbox[0]
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(min(delay, 0.05))
                continue
            with self._outbox_ready:
                self._outbox.popleft()
            self._udp.sendto(datagram, self._tracker_to)

    # -- running ---------------------------------------------------------------------------
    def start(self) -> RigEmulator:
        import gc
        gc.collect()
        gc.freeze()     # no full collections over the setup's heap while serving (see RigPlant.reset)
        for target in (self._serial_loop, self._physics_loop, self._tracker_sender):
            thread = threading.Thread(target=target, daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=2)
        for closer in (getattr(self, "_conn", None), self._server, self._udp):
            if closer is not None:
                closer.close()
        if self._server is None:
            os.close(self._master)
            os.close(self._slave)

    def __enter__(self) -> RigEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def state(self) -> dict:
        with self._lock:
            return {"setpoints": self.setpoints.tolist(), "flags": self.flags,
                    "rejected": self.reader.n_rejected, "replies": self.n_replies,
                    "dropped": self.n_dropped, "corrupted": self.n_corrupted,
                    "watchdog_vents": self.n_watchdog_vents, "vent_commands": self.n_vent_commands,
                    "tracker_frames": self.n_tracker_frames, "tracker_dropped": self.n_tracker_dropped,
                    "tracker_phase_s": self.tracker_phase, "tracker_clock_offset_s": self.clock_offset,
                    "tracker_clock_drift": self.clock_drift}
