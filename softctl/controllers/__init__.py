"""Controllers (``softctl.controllers``), each faithful to its source.

- :class:`AdapJ`: the adaptive extended Jacobian controller (eq. 2.9-2.12).
- :class:`Jacobian`: Yip & Camarillo 2014 (eq. 2.1-2.3), the action as a QP or eq. 2.2.
- :class:`IterativeMPC`: Tang et al. 2019, linear model + Gauss-Newton, QP action.
- :class:`RNN`: Chen et al. 2023, LSTM inverse model (``RNN_100``: trained on 100 samples).
- :class:`IFC`: Li et al. 2024, the RNN with online error compensation.
- :class:`NMPC`: nonlinear MPC with an EKF (or MHE) on the plant's own model, the
  model-based reference (not in the paper).

All meet :class:`softctl.Controller`; a measurement that is missing or not
finite makes each of them hold its last action and learn nothing.
"""

from .adapj import AdapJ
from .jacobian import Jacobian
from .mpc import IterativeMPC
from .nmpc import NMPC
from .rnn import IFC, RNN

__all__ = ["AdapJ", "Jacobian", "IterativeMPC", "RNN", "IFC", "NMPC"]
