"""The selector: performance indices, the selection policy and the disturbance observer.
Pure computation, no I/O."""

from cloudapc.selector.indices import IndexAccumulator, sse_per_output
from cloudapc.selector.observer import DisturbanceObserver
from cloudapc.selector.policy import Decision, IndexKind, Policy, Score, score, select

__all__ = [
    "Decision", "DisturbanceObserver", "IndexAccumulator", "IndexKind", "Policy", "Score",
    "score", "select", "sse_per_output",
]
