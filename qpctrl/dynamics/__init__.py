"""Closed-loop dynamics (000 §4): the inverse dynamic model of the closed chain (eq. 13, 21-24), its
minimum-norm version for redundant actuators (eq. 25-27), the direct model (§4.3), a simulator
that integrates it (RK4, Baumgarte's stabilisation of the closure), and a joint PD law with an
external wrench for it (002 eq. 51)."""

from qpctrl.errors import SingularSchemeError

from .closed_loop import OBJECT_BOX, ClosedLoopDynamics, ReducedTerms, box_inertia
from .pd import JointPD, critical_damping
from .simulation import Integrator, SimulationRecord, simulate

__all__ = [
    "OBJECT_BOX",
    "ClosedLoopDynamics",
    "Integrator",
    "JointPD",
    "ReducedTerms",
    "SimulationRecord",
    "SingularSchemeError",
    "box_inertia",
    "critical_damping",
    "simulate",
]
