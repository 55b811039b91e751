"""The selector: performance indices, the selection policy, the disturbance observer, every
controller's shadow loop on its copy of the plant model, and the judging of the controller in
control on the real plant. Pure computation, no I/O."""

from cloudapc.selector.indices import IndexAccumulator, sse_per_output
from cloudapc.selector.judge import Judgement, RealRecord, flagged
from cloudapc.selector.observer import DisturbanceObserver, DisturbanceTracker
from cloudapc.selector.policy import Decision, IndexKind, Policy, Score, beats, score, select
from cloudapc.selector.shadow import Clamp, output_bounds, shadow_move, shadow_observation

__all__ = [
    "Clamp", "Decision", "DisturbanceObserver", "DisturbanceTracker", "IndexAccumulator",
    "IndexKind", "Judgement",
    "Policy", "RealRecord", "Score", "beats", "flagged", "output_bounds", "score", "select",
    "shadow_move", "shadow_observation", "sse_per_output",
]
