"""Multi-point compliance control (002): the joint stiffness that realises a desired compliance of
the held object and of virtual objects on the links (eq. 28-50), and the compliance a closed chain
physically shows under a joint stiffness (its statics: the reference a small force measures)."""

from .design import ROWS, Design, Target, design_stiffness
from .multipoint import Maps, MultiPointCompliance, VirtualObject
from .statics import static_compliance, stiffen_free_motions
from .stiffness import StiffnessSolution, joint_stiffness, max_rank_decomposition

__all__ = [
    "ROWS",
    "Design",
    "Maps",
    "MultiPointCompliance",
    "StiffnessSolution",
    "Target",
    "VirtualObject",
    "design_stiffness",
    "joint_stiffness",
    "max_rank_decomposition",
    "static_compliance",
    "stiffen_free_motions",
]
