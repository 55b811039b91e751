"""The plugin conformance kit: named checks run on a plugin through the production sandbox and
wire protocol (``cloudapc-conformance``, and ``parametrize_with_checks`` for pytest)."""

from cloudapc.conformance.checks import CHECKS, Check, CheckFailed, CheckSkipped
from cloudapc.conformance.guard import (
    K_DWELL,
    Stability,
    SwitchingTooFast,
    assess,
    guard_horizon,
    switching_interval,
)
from cloudapc.conformance.harness import Harness, Target
from cloudapc.conformance.kit import (
    KitError,
    Report,
    Result,
    check_names,
    resolve,
    run_kit,
    run_one,
    select_checks,
)
from cloudapc.conformance.response import Loop, measure_loops

__all__ = [
    "CHECKS", "K_DWELL", "Check", "CheckFailed", "CheckSkipped", "Harness", "KitError", "Loop",
    "Report", "Result", "Stability", "SwitchingTooFast", "Target", "assess", "check_names",
    "guard_horizon", "measure_loops", "resolve", "run_kit", "run_one", "select_checks",
    "switching_interval",
]
