"""The oracle's copy of a sandboxed controller (docs/oracle.md) misbehaving: it costs the live
controller nothing when it ends, and only a restart when it breaks the wire.

Each fixture is the fixtures' velocity-form PI live, wins the first horizon of the 1 h scenario
and holds the plant from k = 250; its copy, forked at each horizon's start and released at the
horizon's end, attacks at its fifth tick.
"""

from __future__ import annotations

from sandbox_support import LOCAL, Fixtures, cgroups_left, check_finished, compete, wait_gone


def test_a_copy_that_exits_is_the_oracles_crash_and_nothing_else(
    fixtures: Fixtures, tmp_path
) -> None:
    name = "hostile_copy_exit"
    run = compete(fixtures, [name], tmp_path)
    report = check_finished(run, name, fixtures)
    assert report["verdicts"] == [], report["verdicts"]  # the live controller never faulted
    assert run.events("fallback") == [] and run.events("restart") == []
    assert report["horizons"][1]["active"] == name
    for h in report["horizons"]:
        o = h["oracle"]
        assert o["reasons"][name].startswith("fault: crash: its copy for the oracle: the "
                                             "controller's copy ended with status 3"), o
        assert o["eligible"][name] is False and o["eligible"][LOCAL] is True
        assert o["winner"] == LOCAL and o["missing"] == {}
    assert run.log(name).count(b"ATTACK copy exit") == 2
    assert wait_gone(name) == []
    assert cgroups_left(run) == []


def test_a_copy_that_spins_times_out_and_its_sandbox_is_restarted(
    fixtures: Fixtures, tmp_path
) -> None:
    name = "hostile_copy_spin"
    run = compete(fixtures, [name], tmp_path)
    report = check_finished(run, name, fixtures)
    faults = [(e["k"], e["verdict"], e["detail"]) for e in run.events("fault", name)]
    lost = ("its copy for the oracle: it broke the wire (no whole answer to a tick); the sandbox "
            "was stopped")
    assert faults == [(250, "crash", lost), (500, "crash", lost)], faults
    # restarted before the next horizon, and handed the plant it had won (bumplessly: fresh)
    assert [e["k"] for e in run.events("restart", name)] == [250]
    assert run.events("fallback") == []
    assert report["horizons"][1]["active"] == name
    for h in report["horizons"]:
        reason = h["oracle"]["reasons"][name]
        assert reason.startswith("fault: timeout: spent ") and "over its budget" in reason, reason
    assert wait_gone(name) == []
    assert cgroups_left(run) == []
