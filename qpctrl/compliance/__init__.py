"""Multi-point compliance control (002): the joint stiffness that realises a desired compliance of
the held object and of virtual objects on the links (eq. 28-50), and the compliance a closed chain
physically shows under a joint stiffness (its statics: the reference a small force measures), and
whether that stiffness holds the chain under a finite load (its static equilibrium along the load
and its linear buckling load: 002's design is a small-displacement one)."""

from .design import ROWS, Design, Target, design_stiffness
from .multipoint import Maps, MultiPointCompliance, VirtualObject
from .stability import Buckling, Equilibrium, buckling_load, equilibrium_path
from .statics import static_compliance, stiffen_free_motions
from .stiffness import StiffnessSolution, joint_stiffness, max_rank_decomposition

__all__ = [
    "ROWS",
    "Buckling",
    "Design",
    "Equilibrium",
    "Maps",
    "MultiPointCompliance",
    "StiffnessSolution",
    "Target",
    "VirtualObject",
    "buckling_load",
    "design_stiffness",
    "equilibrium_path",
    "joint_stiffness",
    "max_rank_decomposition",
    "static_compliance",
    "stiffen_free_motions",
]
