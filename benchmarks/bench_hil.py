"""The rig's loop against the emulator: jitter, overruns, dropouts and measurement age at 10 and
100 Hz, on an idle machine and under load, with and without ``--realtime``.

    python benchmarks/bench_hil.py [seconds]       # default 60 s per row

Each row runs in its own process: the emulator (`softctl hil emulate`, real time, 100 Hz
tracker, always with ``--realtime``: it stands for the rig's hardware, which the load on this
computer does not slow) over TCP and UDP on loopback, and the loop, RigPlant with the default
``pacing="auto"`` and a sine action, as in a run without a controller. "load" starts two
CPU-bound processes (one per core of this machine) before the row and stops them after it;
"realtime" (idle and under load) calls :func:`softctl.hil.realtime.enable_realtime` in the loop's process first (what
``softctl hil run --realtime`` does). Each condition also times the bare sleep-and-spin wait with
no I/O at all: the floor the scheduler sets for any loop, with its count of wake-ups more than
half a period late (in the rig's loop, each would be a "late" dropout).

Goal on an idle machine: at 100 Hz, p99 jitter <= 1 ms, no overruns, no dropouts. On the
2-core VM this was written on, the plain idle loop meets the p99 but loses 1 to 4 steps in
6000 to stalls of 5-20 ms that the bare wait loop shows too; the "idle + realtime" row is
the same loop with ``--realtime``. Jitter is the
wake-up's lateness after its tick (clock pacing) or after its frame's due arrival (tracker
pacing: capture plus the declared latency, so a frame the emulator's thread held back adds
the hold);
an overrun is a step that began after its tick or frame; age is a measurement's time from
capture to use; "late" is each action's time after its measurement was due (beyond half a
period, the next measurement is a dropout "late": softctl.hil.rig).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np


def measure(rate: float, seconds: float) -> dict:
    from softctl.hil.rig import RigPlant
    from softctl.hil.tracker import UdpTracker
    from softctl.hil.valves import ValveBoard

    tracker = UdpTracker(port=0)
    emulator = subprocess.Popen([sys.executable, "-m", "softctl.cli", "hil", "emulate", "--serial",
                                 "tcp://127.0.0.1:0", "--tracker", f"udp://127.0.0.1:{tracker.address[1]}",
                                 "--realtime"], stdout=subprocess.PIPE, text=True)
    try:
        address = emulator.stdout.readline().split()[-1]
        with RigPlant(ValveBoard(address), tracker, dt=1 / rate, settle=0.5) as rig:
            rig.reset()
            for k in range(int(seconds * rate)):
                rig.step([0.4 * np.sin(k / (2 * rate)), 0.3 * np.cos(k / (3 * rate))])
            return rig.timing()
    finally:
        emulator.terminate()
        emulator.wait()
        tracker.close()


def bare_loop(rate: float, seconds: float) -> dict:
    """The same wait (sleep, then spin the last 1.5 ms) with no serial, tracker or log."""
    period, spin = 1 / rate, 0.0015
    late = []
    tick = time.monotonic() + period
    for _ in range(int(seconds * rate)):
        remaining = tick - time.monotonic()
        if remaining > spin:
            time.sleep(remaining - spin)
        while time.monotonic() < tick:
            pass
        late.append(time.monotonic() - tick)
        tick += period
        if time.monotonic() > tick:      # the same re-anchoring as RigPlant
            tick = time.monotonic() + period
    late = np.array(late) * 1e6
    # wake-ups later than half a period: in the rig's loop, each is a step that cannot end in
    # time (a "late" dropout, softctl.hil.rig), whatever the loop does
    return {"p50": float(np.median(late)), "p99": float(np.percentile(late, 99)), "max": float(late.max()),
            "stalls": int((late > 0.5e6 * period).sum())}


def _one(kind: str, rate: float, seconds: float, realtime: bool) -> None:
    """A row, in this (child) process; prints its figures as JSON."""
    refused = []
    if realtime:
        from softctl.hil.realtime import enable_realtime
        refused = enable_realtime()
    figures = measure(rate, seconds) if kind == "rig" else bare_loop(rate, seconds)
    print(json.dumps({**figures, "refused": refused}))


def _row(kind: str, rate: float, seconds: float, realtime: bool) -> dict:
    cmd = [sys.executable, __file__, "--one", kind, str(rate), str(seconds)] + (["--realtime"] if realtime else [])
    done = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def _fmt(x, spec):
    return "-" if x is None else format(x, spec)


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0
    print(f"RigPlant against the emulator (100 Hz tracker), {seconds:g} s per row")
    print(f"{'rate':>7} {'steps':>6} {'jitter p50':>11} {'p99':>9} {'max':>9} {'overruns':>9} "
          f"{'exec p99':>9} {'retries':>8} {'dropouts':>9} {'age p50':>8} {'age p99':>8} "
          f"{'late p99':>9} {'pacing':>8}  condition")
    bare = []
    for condition, load, realtime in (("idle", False, False), ("idle + realtime", False, True),
                                      ("load", True, False), ("load + realtime", True, True)):
        hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)] if load else []
        try:
            for rate in (10.0, 100.0):
                t = _row("rig", rate, seconds, realtime)
                note = f" (refused: {'; '.join(t['refused'])})" if t["refused"] else ""
                print(f"{rate:5.0f}Hz {t['steps']:6d} {t['jitter_us_median']:9.1f}us {t['jitter_us_p99']:7.0f}us "
                      f"{t['jitter_us_max']:7.0f}us {t['overruns']:9d} {t['exec_us_p99']:7.0f}us "
                      f"{t['serial_retries']:8d} {t['tracker_dropouts']:9d} "
                      f"{_fmt(t['age_ms_median'], '6.2f')}ms {_fmt(t['age_ms_p99'], '6.2f')}ms "
                      f"{_fmt(t['lateness_ms_p99'], '7.2f')}ms {t['pacing']:>8}  {condition}{note}", flush=True)
                reasons = t["tracker_dropouts_by_reason"]
                if reasons:
                    print(f"{'':7} dropouts by reason: {reasons}", flush=True)
            for rate in (10.0, 100.0):
                bare.append((condition, rate, _row("bare", rate, seconds, realtime)))
        finally:
            for hog in hogs:
                hog.kill()
                hog.wait()
    for condition, rate, b in bare:
        print(f"{rate:5.0f}Hz bare wait loop, no I/O, {condition}: jitter p50 {b['p50']:.1f}us  "
              f"p99 {b['p99']:.0f}us  max {b['max']:.0f}us  wake-ups > half a period late: {b['stalls']}")
    print("goal at 100 Hz on an idle machine: p99 jitter <= 1000 us, no overruns, no dropouts")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--one":
        _one(sys.argv[2], float(sys.argv[3]), float(sys.argv[4]), "--realtime" in sys.argv)
    else:
        main()
