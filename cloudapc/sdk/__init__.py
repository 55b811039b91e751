"""Building blocks for controllers: discretisation, state-space control with back-initialisation
and anti-windup, a Kalman observer with input-disturbance states, condensed MPC and constraints,
and tuning stated free of the spec's units (``MPCTuning``, docs/scaling.md)."""

from typing import TYPE_CHECKING, Any

from cloudapc.sdk.constraints import cap_while_at_lower, clamp_move, move_limits
from cloudapc.sdk.discrete import discretise
from cloudapc.sdk.feedback import FeedbackController, balancing_input
from cloudapc.sdk.mpc import (
    CondensedMPC,
    MPCSettings,
    MPCSolution,
    blocking_matrix,
    linear_prediction,
)
from cloudapc.sdk.mpc_controller import MPCLoop, ObserverMPC
from cloudapc.sdk.observer import KalmanObserver, augment, kalman_gain
from cloudapc.sdk.statespace import StateSpaceController, pi_matrix
from cloudapc.sdk.tuning import MPCTuning, Ranges
from cloudapc.sdk.vectors import SpecArrays, index_of, parameter

if TYPE_CHECKING:  # for type checkers as if imported here; at run time on first use, below
    from cloudapc.sdk.nonlinear import Compiled, model_function, rk4_function

#: CasADi is imported by the controllers that use the nonlinear model only (it takes a fifth of a
#: second to import, at every sandbox start)
_NONLINEAR = ("Compiled", "model_function", "rk4_function")


def __getattr__(name: str) -> Any:
    if name in _NONLINEAR:
        from cloudapc.sdk import nonlinear

        return getattr(nonlinear, name)
    raise AttributeError(f"module 'cloudapc.sdk' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)


__all__ = [
    "Compiled", "CondensedMPC", "FeedbackController", "KalmanObserver", "MPCLoop", "MPCSettings",
    "MPCSolution", "MPCTuning", "ObserverMPC", "Ranges", "SpecArrays", "StateSpaceController",
    "augment", "balancing_input", "blocking_matrix", "cap_while_at_lower", "clamp_move",
    "discretise", "index_of", "kalman_gain", "linear_prediction", "model_function",
    "move_limits", "parameter", "pi_matrix", "rk4_function",
]
