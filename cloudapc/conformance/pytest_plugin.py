"""The kit inside a vendor's own test suite (a ``pytest11`` plugin, loaded with cloudapc)::

    from cloudapc.conformance.pytest_plugin import parametrize_with_checks

    @parametrize_with_checks("my-controller")            # or a path: "." for this source tree
    def test_conformance(conformance_check):
        conformance_check()

One test per check, with ids such as ``my-controller:bounds``. A check that does not apply is
``pytest.skip`` with its reason (pytest counts and prints skips); ``expected_fail={"latency":
"why"}`` marks a check strictly expected to fail, so the test fails once it starts passing.
Advisory checks that fail are failures too unless declared: a vendor's suite should know.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from typing import Any

import pytest


@functools.cache
def _target(what: str) -> Any:
    from cloudapc.conformance.kit import resolve

    return resolve(what)  # a path is installed once per test session


class ConformanceFailure(AssertionError):
    """The plugin failed a check (what an expected failure may catch, and nothing else)."""


class _Run:
    """The callable a parametrized test receives: it runs one check and turns the outcome
    into pytest's terms."""

    def __init__(self, what: str, check: str, plant: str) -> None:
        self.what, self.check, self.plant = what, check, plant

    def __repr__(self) -> str:
        return f"{self.what}:{self.check}"

    def __call__(self) -> None:
        from cloudapc.conformance.kit import run_one, select_checks
        from cloudapc.market.trust import Admission, TrustStore
        from cloudapc.model import get_plant

        (check,) = select_checks([self.check])
        result = run_one(check, _target(self.what), get_plant(self.plant),
                         Admission(TrustStore.load()))
        if result.status == "skipped":
            pytest.skip(f"{self.check}: {result.message}")
        if result.status == "error":  # the kit's own bug: never taken for an expected failure
            raise RuntimeError(f"{self.check}: {result.message}")
        if result.status != "passed":
            raise ConformanceFailure(f"{self.check} ({check.kind}) {result.status}: "
                                     f"{result.message} (on the real plant of seed "
                                     f"{result.seed}: cloudapc-conformance {self.what} --checks "
                                     f"{self.check} --seed {result.seed} runs it again)")


def parametrize_with_checks(
    target: str, plant: str = "surge-tank", expected_fail: Mapping[str, str] | None = None,
    checks: list[str] | None = None,
) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Parametrize a test over every conformance check (or ``checks``) of ``target``; the test
    takes one argument, ``conformance_check``, and calls it."""
    from cloudapc.conformance.kit import select_checks

    expected = dict(expected_fail or {})
    chosen = select_checks(checks)
    select_checks(list(expected))  # a typo in a check name is an error, not a silent no-op
    params = []
    for c in chosen:
        marks = ([pytest.mark.xfail(strict=True, reason=expected[c.name],
                                    raises=ConformanceFailure)]
                 if c.name in expected else [])
        params.append(pytest.param(_Run(target, c.name, plant), id=f"{target}:{c.name}",
                                   marks=marks))
    return pytest.mark.parametrize("conformance_check", params)


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "conformance: a cloudapc conformance-kit check")
