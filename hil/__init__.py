"""Hardware-in-the-loop adapter for the pneumatic rig (``softctl.hil``).

The rig (Arduino MEGA valves over pyserial, Vicon tracking) becomes a
:class:`softctl.Plant`. Not built yet: this package holds its place in the
layout; see the project's HIL issue for what it will contain.
"""

__all__: list[str] = []
