"""Real-time scheduling for the rig loop: SCHED_FIFO, locked memory, a pinned CPU.

Usage (it changes the calling process's scheduling)::

    for line in enable_realtime(priority=50, cpu=1):
        print(line)              # what could not be had, one line each

Each part is tried on its own and may be refused (no ``CAP_SYS_NICE`` /
``CAP_IPC_LOCK``, a container, another OS); the run goes on without it.

- ``SCHED_FIFO`` at ``priority`` (1-99, :func:`os.sched_setscheduler`): the
  loop runs before every normal process, so CPU-bound work elsewhere cannot
  delay its wake-ups. A FIFO process that never sleeps starves the CPU it is
  on; the rig loop sleeps most of each period.
- ``mlockall(MCL_CURRENT | MCL_FUTURE)`` (libc, through ctypes): no page of
  the process is swapped out or faulted in lazily mid-run.
- CPU affinity (:func:`os.sched_setaffinity`) to ``cpu`` (default: the last
  CPU), away from where the kernel and interrupts usually land.

Ask for it after the heavy set-up, and leave it for heavy work in between
(:func:`normal_priority`): a FIFO thread that computes for a second --
imports, a CasADi JIT compile (and the compiler it starts, which inherits the
policy), fitting a controller -- holds its CPU for that second against every
normal process *and* every other FIFO thread of its priority. Measured here:
two rig emulators starting at once under ``--realtime`` kept a third
emulator's serial thread off both CPUs for 180 ms, and its rig loop stopped
on "no valid reply from the valve board".
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os

__all__ = ["enable_realtime", "normal_priority"]

_MCL_CURRENT, _MCL_FUTURE = 1, 2      # Linux <sys/mman.h>


def enable_realtime(priority: int = 50, cpu: int | None = None, *, pin: bool = True) -> list[str]:
    """Ask for SCHED_FIFO, mlockall and (with ``pin``) CPU affinity; return a message for each
    refused part. Threads started afterwards inherit the policy."""
    refused = []
    if not 1 <= priority <= 99:
        raise ValueError(f"SCHED_FIFO priority must be 1..99, got {priority}")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as exc:
        refused.append(f"SCHED_FIFO priority {priority}: {exc}")
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            refused.append(f"mlockall: {os.strerror(ctypes.get_errno())}")
    except (AttributeError, OSError) as exc:
        refused.append(f"mlockall: {exc}")
    if not pin:
        return refused
    try:
        cpus = sorted(os.sched_getaffinity(0))
        chosen = cpus[-1] if cpu is None else int(cpu)
        os.sched_setaffinity(0, {chosen})
    except (AttributeError, OSError, ValueError) as exc:
        refused.append(f"CPU affinity: {exc}")
    return refused


@contextlib.contextmanager
def normal_priority():
    """Run the block under the normal scheduler (``SCHED_OTHER``) and restore the calling
    thread's policy after it: for computing work (fitting a controller) inside a real-time
    run. Threads the block starts keep the normal policy. Does nothing where the thread is
    not real-time or the OS has no scheduling policies."""
    try:
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    except (AttributeError, OSError):
        policy = None
    if policy not in (getattr(os, "SCHED_FIFO", None), getattr(os, "SCHED_RR", None)):
        yield
        return
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    try:
        yield
    finally:
        os.sched_setscheduler(0, policy, param)
