"""The selector: the selection policy, every controller's shadow loop on its copy of the plant
model, and the judging of the controller in control on the real plant. Pure computation, no I/O.
(The performance indices are ``cloudapc.indices``, the disturbance observer ``cloudapc.observer``:
the site uses them too, and imports nothing of the selector.)"""

from cloudapc.selector.judge import Judgement, RealRecord, flagged
from cloudapc.selector.policy import Decision, Policy, Score, beats, score, select
from cloudapc.selector.shadow import Clamp, ShadowCopy, shadow_move, shadow_observation

__all__ = [
    "Clamp", "Decision", "Judgement", "Policy", "RealRecord", "Score", "beats",
    "ShadowCopy", "flagged", "score", "select", "shadow_move", "shadow_observation",
]
