"""Analysis of the closed chain (001): mobility four ways, screw systems and motion modes,
singularities, actuation schemes, the facts a robot's model declares, and the report of it all."""

from .loci import ConstraintLocus, Locus, centres, constraint_loci, limb_loci, scheme_conditions
from .mobility_methods import (
    CGKMobility,
    GoguMobility,
    Mobility,
    MotionMode,
    RankMobility,
    ScrewMobility,
    mobility,
    mobility_cgk,
    mobility_gogu,
    mobility_rank,
    mobility_screw,
    motion_mode,
)
from .report import analyze, format_report
from .schemes import (
    ActuationScheme,
    SchemeTable,
    actuation_scheme,
    actuation_schemes,
    per_arm_schemes,
    scheme_count,
)
from .screws import ChainScrews, Screw, chain_screws
from .singularity import (
    Singularities,
    Singularity,
    actuation_singularity,
    constraint_singularity,
    limb_singularity,
    singularities,
)

__all__ = [
    "ActuationScheme",
    "CGKMobility",
    "ChainScrews",
    "ConstraintLocus",
    "GoguMobility",
    "Locus",
    "Mobility",
    "MotionMode",
    "RankMobility",
    "SchemeTable",
    "Screw",
    "ScrewMobility",
    "Singularities",
    "Singularity",
    "actuation_scheme",
    "actuation_schemes",
    "actuation_singularity",
    "analyze",
    "centres",
    "chain_screws",
    "constraint_loci",
    "constraint_singularity",
    "format_report",
    "limb_loci",
    "limb_singularity",
    "mobility",
    "mobility_cgk",
    "mobility_gogu",
    "mobility_rank",
    "mobility_screw",
    "motion_mode",
    "per_arm_schemes",
    "scheme_conditions",
    "scheme_count",
    "singularities",
]
