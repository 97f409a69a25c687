"""The rig's fixed-rate loop against the emulator: jitter and overruns at 10 and 100 Hz.

    python benchmarks/bench_hil.py [seconds]       # default 60 s per rate

The emulator (`softctl hil emulate`, real time) runs in its own process over
TCP and UDP on loopback; the loop is RigPlant with a sine action, as in a run
without a controller. Goal: at 100 Hz, p99 jitter <= 1 ms and no overruns.
Jitter is each wake-up's lateness after its tick; an overrun is a step that
began after its tick had passed.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from softctl.hil.rig import RigPlant
from softctl.hil.tracker import UdpTracker
from softctl.hil.valves import ValveBoard


def measure(rate: float, seconds: float) -> dict:
    tracker = UdpTracker(port=0)
    emulator = subprocess.Popen([sys.executable, "-m", "softctl.cli", "hil", "emulate", "--serial",
                                 "tcp://127.0.0.1:0", "--tracker", f"udp://127.0.0.1:{tracker.address[1]}"],
                                stdout=subprocess.PIPE, text=True)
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
    """The same wait (sleep, then spin the last 1.5 ms) with no serial, tracker or log:
    the floor this machine's scheduler sets for any loop."""
    import time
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
    return {"p50": np.median(late), "p99": np.percentile(late, 99), "max": late.max()}


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0
    print(f"RigPlant against the emulator, {seconds:g} s per rate")
    print(f"{'rate':>7} {'steps':>6} {'jitter p50':>11} {'p99':>9} {'max':>9} {'overruns':>9} "
          f"{'exec p99':>9} {'retries':>8} {'dropouts':>9}")
    for rate in (10.0, 100.0):
        t = measure(rate, seconds)
        print(f"{rate:5.0f}Hz {t['steps']:6d} {t['jitter_us_median']:9.1f}us {t['jitter_us_p99']:7.0f}us "
              f"{t['jitter_us_max']:7.0f}us {t['overruns']:9d} {t['exec_us_p99']:7.0f}us "
              f"{t['serial_retries']:8d} {t['tracker_dropouts']:9d}")
    for rate in (10.0, 100.0):
        b = bare_loop(rate, seconds)
        print(f"{rate:5.0f}Hz bare wait loop, no I/O: jitter p50 {b['p50']:.1f}us  p99 {b['p99']:.0f}us  "
              f"max {b['max']:.0f}us")
    print("goal at 100 Hz: p99 jitter <= 1000 us, no overruns")


if __name__ == "__main__":
    main()
