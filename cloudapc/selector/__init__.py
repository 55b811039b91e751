"""The selector: performance indices and the selection policy. Pure functions, no I/O."""

from cloudapc.selector.indices import IndexAccumulator, sse_per_output
from cloudapc.selector.policy import Decision, IndexKind, Policy, Score, score, select

__all__ = [
    "Decision", "IndexAccumulator", "IndexKind", "Policy", "Score", "score", "select",
    "sse_per_output",
]
