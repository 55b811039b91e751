"""Input/output controllability analysis of a plant (the seed's appendix): ranks, poles and
zeros, RGA, scaled singular values against frequency and ``G~^-1 G~_d``."""

from cloudapc.analysis.controllability import (
    SCALING_RULES,
    Analysis,
    PolesZeros,
    Rejection,
    RelativeGains,
    ScaledModels,
    Scaling,
    ScalingRule,
    SingularValues,
    StateStructure,
    analyze,
    frequency_grid,
    scaling_matrices,
)
from cloudapc.analysis.figures import write_singular_values
from cloudapc.analysis.numerics import (
    Residue,
    controllability_matrix,
    frequency_response,
    invariant_zeros,
    modes,
    observability_matrix,
    residues,
    rga,
    transfer_strings,
)
from cloudapc.analysis.report import AnalysisReport, to_report
from cloudapc.analysis.tables import analysis_view

__all__ = [
    "SCALING_RULES", "Analysis", "AnalysisReport", "PolesZeros", "Rejection", "RelativeGains",
    "Residue", "ScaledModels", "Scaling", "ScalingRule", "SingularValues", "StateStructure",
    "analysis_view", "analyze", "controllability_matrix", "frequency_grid",
    "frequency_response", "invariant_zeros", "modes", "observability_matrix", "residues", "rga",
    "scaling_matrices", "to_report", "transfer_strings", "write_singular_values",
]
