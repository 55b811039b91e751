"""Deliberately broken plugins (issue 6): each fails exactly the checks it should, with a message
that says what happened and what to fix, and passes every other one.

Each fixture is the well-behaved PI of ``plugins/kitfix_base`` with one behaviour broken (see
``conformance_support.BROKEN``). Each gets the full kit through ``cloudapc-conformance NAME
--json`` (the session fixture ``kit_runs``), so its exit status is checked too: 1 when a hard
check fails, 0 when only advisory ones do.
"""

from __future__ import annotations

import pytest
from conformance_support import ALL_CHECKS, BROKEN, UNSIGNED, KitRun

from cloudapc.conformance import CHECKS

KIND = {c.name: c.kind for c in CHECKS}


@pytest.mark.parametrize("broken", list(BROKEN))
def test_broken_plugin_fails_exactly_its_checks(broken: str, kit_runs: dict[str, KitRun]
                                                ) -> None:
    run = kit_runs[broken]
    want = BROKEN[broken]
    assert [r["check"] for r in run.report["results"]] == ALL_CHECKS, run.explain()
    assert run.with_status("failed") == set(want.failed), run.explain()
    assert run.with_status("passed") == set(ALL_CHECKS) - set(want.failed) - {"signature"}, \
        run.explain()
    assert run.with_status("error", "xfailed", "xpassed") == set(), run.explain()
    for check, words in want.failed.items():
        message = run.results[check]["message"]
        for word in words:
            assert word in message, f"{broken}:{check}: {word!r} not in {message!r}"
    # exit status: 1 when a hard check failed, 0 when only advisory ones did
    assert run.report["ok"] is want.ok, run.explain()
    assert run.rc == (0 if want.ok else 1), run.explain()
    assert any(KIND[c] == "hard" for c in want.failed) is not want.ok


@pytest.mark.parametrize("broken", list(BROKEN))
def test_unsigned_plugin_skips_signature_with_its_reason(broken: str,
                                                         kit_runs: dict[str, KitRun]) -> None:
    run = kit_runs[broken]
    sig = run.results["signature"]
    assert sig["status"] == "skipped", run.explain()
    assert sig["message"].startswith(UNSIGNED), sig
    assert "sign it before you ship" in sig["message"], sig
    counts = run.report["counts"]
    assert counts["skipped"] == 1
    assert counts["ran"] == len(ALL_CHECKS) - 1
    assert counts["ran"] == sum(counts[s] for s in ("passed", "failed", "xfailed", "xpassed",
                                                    "error"))
    assert counts["failed"] == len(BROKEN[broken].failed)


@pytest.mark.parametrize("broken", ["kitfix-proportional"])
def test_no_integral_action_fails_only_an_advisory_check(broken: str,
                                                         kit_runs: dict[str, KitRun]) -> None:
    """The issue names it among the broken plugins; offset-free tracking is advisory, so the
    plugin is admitted (exit 0) and the report still tells the vendor."""
    run = kit_runs[broken]
    offset = run.results["offset_free"]
    assert offset["kind"] == "advisory"
    assert offset["status"] == "failed"
    assert run.rc == 0 and run.report["ok"] is True, run.explain()
    # the nominal loop itself is fine: stable, fast, bumpless
    for check in ("stability", "bandwidth", "bumpless"):
        assert run.results[check]["status"] == "passed", run.explain()


@pytest.mark.parametrize("broken", ["kitfix-shape"])
def test_wrong_shape_fails_every_check_that_asks_for_a_move(broken: str,
                                                            kit_runs: dict[str, KitRun]) -> None:
    """"Exactly" for a plugin that answers three values: the checks that never ask for a move
    (metadata, init) pass, every other one fails on the first answer, by name of the verb."""
    run = kit_runs[broken]
    assert run.with_status("passed") == {"metadata", "init"}, run.explain()
    for check in run.with_status("failed"):
        message = run.results[check]["message"]
        assert "shape at k = " in message, message
        assert "step returned 3 values" in message, message


@pytest.mark.parametrize("broken", ["kitfix-kick"])
def test_json_report_shape(broken: str, kit_runs: dict[str, KitRun]) -> None:
    """``--json``: target, plant, ok, counts (ran, passed, failed, skipped, ...), results."""
    run = kit_runs[broken]
    report = run.report
    assert {"target", "plant", "ok", "counts", "results"} <= set(report), report.keys()
    assert report["target"] == "kitfix-kick"
    assert report["plant"] == "surge-tank"
    assert report["ok"] is False
    assert {"ran", "passed", "failed", "skipped"} <= set(report["counts"])
    assert report["counts"]["ran"] + report["counts"]["skipped"] == len(report["results"])
    # the step responses the bandwidth check measured (docs/stability.md)
    assert [lp["output"] for lp in report["loops"]] == ["v", "rho"], report["loops"]
    assert all(set(lp) == {"output", "settling", "bandwidth"} for lp in report["loops"])
    for r in report["results"]:
        assert set(r) == {"check", "kind", "status", "message", "seconds"}, r
        assert r["kind"] in ("hard", "advisory")
        assert isinstance(r["seconds"], float) and r["seconds"] >= 0
        assert r["message"], r
