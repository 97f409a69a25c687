"""Hardware-in-the-loop adapter for the pneumatic rig (``softctl.hil``).

The rig becomes a :class:`softctl.Plant` (:class:`RigPlant`): valves on an
Arduino MEGA over a serial line (:mod:`~softctl.hil.valves`, protocol in
:mod:`~softctl.hil.protocol`, firmware in ``hil/firmware/``), the end position
from a tracker (:mod:`~softctl.hil.tracker`: Vicon, UDP, simulated), a
fixed-rate clock with jitter and overrun accounting, safety limits and a
crash-safe sample log (:mod:`~softctl.hil.log`). :mod:`~softctl.hil.emulator`
plays the rig (firmware protocol and tracker) so all of it runs without
hardware.
"""

__all__: list[str] = []
