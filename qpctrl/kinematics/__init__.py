"""Closed-chain kinematics (000 §3, 001 §3): the chain, the partition of its joints, the loop's two
chains, closing a configuration, random closed samples, and the points tasks and constraints read."""

from .chain import LOCAL, LWA, Blocks, ClosedChain
from .loops import (
    LoopChains,
    closed_configuration,
    closed_samples,
    closed_state_near,
    loop_chains,
    well_conditioned_scheme,
)
from .partition import Partition
from .points import LinkPoint, ObjectFrame

__all__ = [
    "LOCAL",
    "LWA",
    "Blocks",
    "ClosedChain",
    "LinkPoint",
    "LoopChains",
    "ObjectFrame",
    "Partition",
    "closed_configuration",
    "closed_samples",
    "closed_state_near",
    "loop_chains",
    "well_conditioned_scheme",
]
