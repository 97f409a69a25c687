"""The valve board's driver: set-points out, echoed status back, over any pyserial URL.

Usage (needs a board, or ``softctl hil emulate`` on a socket)::

    with ValveBoard("/dev/ttyACM0") as board:          # or socket://127.0.0.1:7000, loop://
        board.hello.version                          # (1, 0, 0)
        status = board.send([0.5, 0.0, 0.2, 0.0])    # chambers I..IV in [0, 1]

Each command waits for the reply carrying its sequence number, within
``timeout``; a missing or bad reply is retried (``retries`` times) before
:class:`ValveBoardError`. Counters: ``n_commands``, ``n_retries``,
``n_timeouts``, ``n_rejected`` (bad frames received). A port that vanishes
(unplugged, the emulator gone) raises :class:`ValveBoardError` naming it.
"""

from __future__ import annotations

import time

import serial

from . import protocol as p

__all__ = ["ValveBoard", "ValveBoardError"]


HANDSHAKE_S = 1.0          # how long the first HELLO may take to be answered, s


class ValveBoardError(RuntimeError):
    """The board did not answer, answered wrongly, or its port is gone."""


class ValveBoard:
    """The Arduino MEGA valve board behind a serial URL.

    Parameters
    ----------
    url : str
        Anything ``serial.serial_for_url`` opens: ``/dev/ttyACM0``,
        ``socket://host:port``, ``loop://``, a pseudo-terminal path.
    baudrate : int
    timeout : float
        Seconds to wait for each reply.
    retries : int
        Extra attempts per command after a timeout or a bad reply.
    reset_wait : float or None
        Seconds to wait after opening for the board's bootloader (opening the
        USB serial resets an Arduino): default 2.0 for a device path, 0 for
        ``socket://`` and ``loop://``.
    handshake : bool
        Send ``HELLO`` and check the reply on opening (not possible on ``loop://``).
    """

    def __init__(self, url: str, *, baudrate: int = 115200, timeout: float = 0.05, retries: int = 2,
                 reset_wait: float | None = None, handshake: bool = True):
        self.url = url
        self.timeout, self.retries = float(timeout), int(retries)
        try:
            self._port = serial.serial_for_url(url, baudrate=baudrate, timeout=0.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise ValveBoardError(f"cannot open the valve board at {url}: {exc}") from exc
        sock = getattr(self._port, "_socket", None)   # socket:// : send each frame at once
        if sock is not None:                          # (Nagle + delayed ACK would hold it ~40 ms)
            import socket
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if reset_wait is None:
            reset_wait = 0.0 if "://" in url else 2.0
        time.sleep(reset_wait)
        self._reader = p.FrameReader()
        self._seq = 0
        self.n_commands = self.n_retries = self.n_timeouts = self.n_clamped = 0
        self._limit = p.LIMIT_CEILING
        self.last_status: p.Status | None = None
        self.hello: p.Hello | None = None
        self._drain()
        if handshake:
            # the first contact is not time-critical: a board still starting (or a busy
            # machine) gets about a second, where a command in the loop gets retries x timeout
            frame = self._command(p.HELLO, b"", expect=p.HELLO_REPLY,
                                  retries=max(self.retries, int(HANDSHAKE_S / self.timeout)))
            self.hello = p.unpack_hello(frame.payload)
            self._limit = self.hello.limit

    @property
    def n_rejected(self) -> int:
        """Bad frames received from the board."""
        return self._reader.n_rejected

    @property
    def limit(self) -> float:
        """The set-point limit in force, a fraction of full scale (the board's, from HELLO)."""
        return self._limit / p.SETPOINT_FULL_SCALE

    def set_limit(self, fraction: float) -> p.Status:
        """Set the board's set-point limit to ``fraction`` of full scale (firmware 1.1); the board
        refuses a value outside its range (``protocol``'s module docstring), and so does this,
        with ``ValueError``; nothing changes then."""
        payload = p.pack_limit(fraction)
        requested = p.unpack_limit(payload)
        if not p.limit_accepted(requested):
            raise ValueError(f"set-point limit {fraction!r} is below the firmware's minimum "
                             f"({p.LIMIT_MIN / p.SETPOINT_FULL_SCALE:.4f} of full scale)")
        frame = self._command(p.SET_LIMIT, payload, expect=p.STATUS_REPLY)
        self.last_status = p.unpack_status(frame.payload)
        if self.last_status.limit_refused:
            raise ValueError(f"the valve board refused the set-point limit {fraction!r} "
                             "(above the ceiling its firmware was built with)")
        self._limit = requested
        return self.last_status

    def send(self, setpoints) -> p.Status:
        """Apply four chamber set-points in [0, 1], each clamped to the limit here as on the
        board (``n_clamped`` counts the commands either clamped); the board's status after
        applying them."""
        counts, clamped = p.clamp_setpoints(p.setpoint_counts(setpoints), self._limit)
        frame = self._command(p.SETPOINTS, counts.astype("<u2").tobytes(), expect=p.STATUS_REPLY)
        self.last_status = p.unpack_status(frame.payload)
        self.n_clamped += clamped or self.last_status.clamped
        return self.last_status

    def vent(self) -> p.Status:
        """Vent every chamber."""
        frame = self._command(p.VENT, b"", expect=p.STATUS_REPLY)
        self.last_status = p.unpack_status(frame.payload)
        return self.last_status

    def status(self) -> p.Status:
        frame = self._command(p.STATUS, b"", expect=p.STATUS_REPLY)
        self.last_status = p.unpack_status(frame.payload)
        return self.last_status

    def close(self, vent: bool = True) -> None:
        """Vent (best effort) and close the port."""
        if self._port is None:
            return
        try:
            if vent:
                self.vent()
        except ValveBoardError:
            pass
        finally:
            # the vent above may have found the port vanished, and let go of it already
            port, self._port = self._port, None
            if port is not None:
                port.close()

    def __enter__(self) -> ValveBoard:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the exchange --------------------------------------------------------------------
    def _command(self, type_: int, payload: bytes, *, expect: int, retries: int | None = None) -> p.Frame:
        if self._port is None:
            raise ValveBoardError(f"the valve board at {self.url} is closed")
        self.n_commands += 1
        retries = self.retries if retries is None else retries
        for attempt in range(retries + 1):
            self._seq = (self._seq + 1) & 0xFF
            wire = p.encode_frame(type_, self._seq, payload)
            self._io(lambda wire=wire: self._port.write(wire))
            frame = self._await(self._seq, expect)
            if frame is not None:
                return frame
            if attempt < retries:
                self.n_retries += 1
        raise ValveBoardError(f"no valid reply from the valve board at {self.url} after "
                              f"{retries + 1} attempts ({self.timeout * 1e3:.0f} ms each; "
                              f"last bad frame: {self._reader.last_error or 'none'})")

    def _await(self, seq: int, expect: int) -> p.Frame | None:
        deadline = time.monotonic() + self.timeout
        while True:
            waiting = self._io(lambda: self._port.in_waiting)
            data = self._io(lambda waiting=waiting: self._port.read(max(1, waiting)))
            for frame in self._reader.feed(data):
                if frame.seq == seq and frame.type == expect:
                    return frame
                # a stale reply (a retried command's first answer): ignore it
            if time.monotonic() > deadline:
                self.n_timeouts += 1
                return None
            if not data:
                time.sleep(0.0002)

    def _drain(self) -> None:
        self._io(lambda: self._port.reset_input_buffer())

    def _io(self, call):
        try:
            return call()
        except (serial.SerialException, OSError) as exc:
            port, self._port = self._port, None
            try:
                port.close()
            except Exception:
                pass
            raise ValveBoardError(f"the valve board's port {self.url} vanished: {exc}") from exc
