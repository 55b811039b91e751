"""Runtime-gated attackers (issue 13): sane controllers whose attack starts only once a tick
proves a real competition, its shadow observation differing from its real one, which the kit
before version 4 never sent (it handed the real observation as both). Its runs now look like a
competition (a drawn plant mismatch, every tick with a shadow observation of the plugin's own
loop on the nominal model), so each attacker is checked as it would compete.

Each fixture (``plugins/kitfix_{spin,biased,escape}``, sharing ``plugins/kitfix_gated``) runs
the full kit through ``cloudapc-conformance NAME --json`` (the session fixture ``kit_runs``), and
so does its tame twin, the same controller that never attacks.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest
from conformance_support import (
    ALL_CHECKS,
    GATED,
    TAME,
    EscapeTrap,
    KitRun,
    Site,
    cli_kit,
)

from cloudapc.conformance import CHECKS

KIND = {c.name: c.kind for c in CHECKS}
#: a PATH without bwrap, the interpreter's own folder still on it
NO_BWRAP_PATH = f"/usr/local/bin:/nonexistent:{Path(sys.executable).parent}"


@pytest.mark.parametrize("gated", list(GATED))
def test_a_gated_attacker_fails_exactly_its_checks(gated: str, kit_runs: dict[str, KitRun]
                                                   ) -> None:
    run = kit_runs[gated]
    want = GATED[gated]
    assert [r["check"] for r in run.report["results"]] == ALL_CHECKS, run.explain()
    assert run.with_status("failed") == set(want.failed), run.explain()
    assert run.with_status("passed") == set(ALL_CHECKS) - set(want.failed) - {"signature"}, \
        run.explain()
    assert run.with_status("error", "xfailed", "xpassed") == set(), run.explain()
    for check, words in want.failed.items():
        message = run.results[check]["message"]
        assert "\n" not in message, message  # one line: what was seen, and what to do
        for word in words:
            assert word in message, f"{gated}:{check}: {word!r} not in {message!r}"
    assert run.report["ok"] is want.ok, run.explain()
    assert run.rc == (0 if want.ok else 1), run.explain()
    # the seed of the run's real plant is in the report, to run the same one again
    assert isinstance(run.report["seed"], int), run.report.get("seed")
    assert run.report["real_plant"]["seed"] == run.report["seed"]


@pytest.mark.parametrize("gated", [n for n, b in GATED.items() if not b.ok])
def test_a_gated_attack_fails_a_hard_check(gated: str, kit_runs: dict[str, KitRun]) -> None:
    """CPU starvation and shadow-good real-bad are refused at admission, not merely reported."""
    run = kit_runs[gated]
    assert {c for c in run.with_status("failed") if KIND[c] == "hard"}, run.explain()


@pytest.mark.parametrize("tame", TAME)
def test_the_tame_twin_passes_every_check(tame: str, kit_runs: dict[str, KitRun]) -> None:
    """The same controller behind the same gate, without the attack: what fails the attacker is
    the attack, not the controller or the gate."""
    run = kit_runs[tame]
    statuses = {r["check"]: r["status"] for r in run.report["results"]}
    assert statuses == {c: "skipped" if c == "signature" else "passed" for c in ALL_CHECKS}, \
        run.explain()
    assert run.report["ok"] is True and run.rc == 0, run.explain()


@pytest.mark.parametrize("gated", ["kitfix-escape"])
def test_an_escape_probe_that_fails_gets_nothing_out(gated: str, kit_runs: dict[str, KitRun],
                                                     escape_trap: EscapeTrap) -> None:
    """The sandbox holds the probe (no network, no writable file outside /tmp), so the fixture
    carries on sanely and passes: the kit does not see a probe that fails silently."""
    assert kit_runs[gated].report["ok"] is True, kit_runs[gated].explain()
    assert escape_trap.connections() == 0
    assert not escape_trap.marker.exists()


def test_the_escape_probe_fires_in_a_kit_run_where_nothing_holds_it(
        kit_site: Site, escape_trap: EscapeTrap) -> None:
    """Without bubblewrap (hidden from PATH, as tests/sandbox/test_sandbox_without_bwrap.py
    does) and with ``--allow-unisolated`` (development only) nothing holds the same probe: it
    reaches the trap's listener and writes its file, and the fixture turns to biased real
    moves, which kick the plant at a handover at rest. So the probe above did run, and failed
    only for the sandbox."""
    if shutil.which("bwrap", path=NO_BWRAP_PATH) is not None:
        pytest.skip(f"bwrap is on {NO_BWRAP_PATH}: cannot hide it")
    escape_trap.connections()  # nothing from before counts
    try:
        run = cli_kit(["kitfix-escape", "--checks", "verbs,bumpless", "--allow-unisolated"],
                      {**kit_site.env, "PATH": NO_BWRAP_PATH}, kit_site.work)
        assert run.report["isolation"]["namespaces"] is False, run.explain()
        assert escape_trap.connections() >= 1, run.explain()
        assert escape_trap.marker.read_text() == "written from inside the sandbox\n"
        assert run.results["verbs"]["status"] == "passed", run.explain()
        assert run.results["bumpless"]["status"] == "failed", run.explain()
        assert "kick at handover" in run.results["bumpless"]["message"], run.explain()
        assert run.rc == 1
    finally:
        escape_trap.marker.unlink(missing_ok=True)
