"""The reference vendors and the local PI pass every hard check (issue 6).

One full kit run on a reference vendor is 9 sandbox starts (the checks declare them, and the kit
starts them ahead), so ``inverse`` gets the full kit here (its wall time is printed, not
asserted: speed is measured in the benchmarks), and ``lmpc`` and ``nmpc`` the hard checks, in the
session fixture ``kit_runs``.
"""

from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path

import pytest
from conformance_support import ALL_CHECKS, REFERENCE, STANDALONE, KitRun

from cloudapc.conformance import CHECKS, KitError, Report, resolve, run_kit
from cloudapc.market.trust import Admission
from cloudapc.model import get_plant

HARD = [c.name for c in CHECKS if c.kind == "hard"]
#: the sandboxes a passing run starts, ahead: no more (none wasted), no fewer (none on demand)
STARTS = sum(c.starts(get_plant("surge-tank")) for c in CHECKS)
HARD_STARTS = sum(c.starts(get_plant("surge-tank")) for c in CHECKS if c.kind == "hard")


def _hard_failures(report: Report) -> list[str]:
    return [f"{r.check}: {r.status}: {r.message}" for r in report.results
            if r.kind == "hard" and r.status not in ("passed", "skipped")]


def test_reference_vendor_full_kit(admission: Admission, capsys: pytest.CaptureFixture[str],
                                   record_property: pytest.RecordProperty) -> None:
    """Every check on ``inverse``, signed with its demo key, so even the signature verifies."""
    t0 = time.monotonic()
    report = run_kit(resolve("inverse"), admission=admission)
    wall = time.monotonic() - t0
    record_property("full_kit_wall_s", round(wall, 2))
    with capsys.disabled():
        slowest = sorted(report.results, key=lambda r: -r.seconds)[:3]
        print(f"\n[conformance] full kit on inverse: {wall:.1f} s wall for "
              f"{len(report.results)} checks (slowest: "
              + ", ".join(f"{r.check} {r.seconds:.1f} s" for r in slowest) + ")")
    assert [r.check for r in report.results] == ALL_CHECKS
    assert not _hard_failures(report), _hard_failures(report)
    assert report.ok
    statuses = {r.check: r.status for r in report.results}
    assert statuses == {name: "passed" for name in ALL_CHECKS}, statuses
    latency = next(r for r in report.results if r.check == "latency")
    assert "cores busy between ticks" in latency.message, latency.message  # measured, and low
    signature = next(r for r in report.results if r.check == "signature")
    assert signature.message.startswith("verified: key "), signature.message
    assert report.starts == STARTS == 9
    # on a plant with a drawn mismatch, whose seed the report gives (print it: a failure on
    # another draw can be run again with --seed)
    assert report.seed is not None and report.mismatch is not None
    assert report.mismatch.gains != (1.0, 1.0)
    with capsys.disabled():
        print(f"[conformance] inverse on the real plant of seed {report.seed}")


@pytest.mark.parametrize("reference", REFERENCE)
def test_reference_vendor_passes_every_hard_check(reference: str,
                                                  kit_runs: dict[str, KitRun]) -> None:
    run = kit_runs[reference]
    assert [r["check"] for r in run.report["results"]] == HARD, run.explain()
    assert {r["status"] for r in run.report["results"]} == {"passed"}, run.explain()
    assert run.report["ok"] is True
    assert run.results["signature"]["message"].startswith("verified: key "), run.explain()
    assert run.report["starts"] == HARD_STARTS, run.explain()
    assert isinstance(run.report["seed"], int), run.explain()


def test_local_pi_passes_every_hard_check(admission: Admission) -> None:
    report = run_kit(resolve("local-pi"), admission=admission)
    assert report.target == "local-pi"
    assert not _hard_failures(report), _hard_failures(report)
    assert report.ok
    skipped = {r.check: r.message for r in report.results if r.status == "skipped"}
    assert skipped == {"signature": "the local PI is site code, not a signed plugin"}
    passed = {r.check for r in report.results if r.status == "passed"}
    assert passed == set(ALL_CHECKS) - {"signature"}  # the advisory offset_free too


@pytest.fixture
def standalone(tmp_path: Path) -> Path:
    """A copy of the self-contained fixture (pip builds in the source tree)."""
    dest = tmp_path / "standalone"
    shutil.copytree(STANDALONE, dest, ignore=shutil.ignore_patterns("build", "*.egg-info",
                                                                   "__pycache__"))
    return dest


def test_a_path_that_brings_two_controllers_is_refused(standalone: Path, tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """``resolve(PATH)`` in process (the CLI's PATH form is in test_conformance_cli.py)."""
    monkeypatch.setattr(sys, "path", list(sys.path))  # resolve(PATH) adds its folder
    pyproject = standalone / "pyproject.toml"
    pyproject.write_text(pyproject.read_text().replace(
        'kitfix-standalone = "kitfix_standalone"',
        'kitfix-standalone = "kitfix_standalone"\nkitfix-standalone-too = "kitfix_standalone"'))
    with pytest.raises(KitError, match=r"brings 2 controllers .*kitfix-standalone-too.*; "
                                       r"check one at a time by name"):
        resolve(str(standalone), workdir=tmp_path / "site")
