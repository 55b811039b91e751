"""The plugin conformance kit: named checks run on a plugin through the production sandbox and
wire protocol (``cloudapc-conformance``, and ``parametrize_with_checks`` for pytest)."""

from cloudapc.conformance.checks import CHECKS, Check, CheckFailed, CheckSkipped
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

__all__ = [
    "CHECKS", "Check", "CheckFailed", "CheckSkipped", "Harness", "KitError", "Report",
    "Result", "Target", "check_names", "resolve", "run_kit", "run_one", "select_checks",
]
