"""Plants as symbolic CasADi models (``softctl.models``).

Every plant here is a :class:`SimulatedPlant`: continuous dynamics written
once as CasADi expressions of the state ``x``, the action ``a`` and the
physical parameters ``p`` (symbolic, so a stiffness sweep only changes
numbers), discretised by a CasADi integrator at the plant's ``dt``.

>>> from softctl.models import PseudoRigidFinger
>>> finger = PseudoRigidFinger()
>>> s0 = finger.reset(seed=0)
>>> s1 = finger.step([0.5])          # hold a = 0.5 for dt, tip x in mm
"""

from .calibration import calibrate
from .finger import PseudoRigidFinger
from .noise import estimate_noise
from .plant import DiscreteModel, SimulatedPlant, SymbolicModel
from .pneumatic import PneumaticManipulator

__all__ = ["SimulatedPlant", "SymbolicModel", "DiscreteModel", "PseudoRigidFinger", "PneumaticManipulator", "calibrate",
           "estimate_noise"]
