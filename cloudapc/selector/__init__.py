"""The selector: performance indices, the selection policy, the disturbance observer and every
controller's shadow loop on its copy of the plant model. Pure computation, no I/O."""

from cloudapc.selector.indices import IndexAccumulator, sse_per_output
from cloudapc.selector.observer import DisturbanceObserver
from cloudapc.selector.policy import Decision, IndexKind, Policy, Score, score, select
from cloudapc.selector.shadow import Clamp, output_bounds, shadow_move, shadow_observation

__all__ = [
    "Clamp", "Decision", "DisturbanceObserver", "IndexAccumulator", "IndexKind", "Policy",
    "Score", "output_bounds", "score", "select", "shadow_move", "shadow_observation",
    "sse_per_output",
]
