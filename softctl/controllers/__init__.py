"""Controllers (``softctl.controllers``), each faithful to its source.

- :class:`AdapJ`: the adaptive extended Jacobian controller (eq. 2.9-2.12).
"""

from .adapj import AdapJ

__all__ = ["AdapJ"]
