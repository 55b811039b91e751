"""The wire in order (issue 13): a hostile plugin can write frames on the host's wire itself,
but an answer to a tick not yet sent, or any frame the platform did not ask for, is a
``protocol`` verdict in the tick it precedes, and the plant falls back as for any protocol
verdict. A tame twin that answers the same way (itself, on the wire, each answer in two chunks)
keeps the plant with no verdict. At start, anything but one Welcome and then one Ready is refused.

Each fixture takes the wire over at ATTACK_K, while it holds the plant (the handover to it is at
k = 250); each test runs ``compete --no-alone`` on the 1 h scenario in a subprocess.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest
from sandbox_support import (
    ATTACK_K,
    LOCAL,
    Fixtures,
    Run,
    cgroups_left,
    check_finished,
    check_unharmed,
    compete,
    wait_gone,
)

N_SAMPLES = 500  # the 1 h scenario: k = 0 .. 499


@pytest.fixture(scope="module")
def wire_run(
    fixtures: Fixtures, tmp_path_factory: pytest.TempPathFactory
) -> Callable[[str], Run]:
    """``compete`` with one fixture, once per module however many tests look at it. Without
    the oracle: these fixtures take the host's wire over and write their answers themselves,
    so the host's own replies (the oracle's copy too) go nowhere."""
    done: dict[str, Run] = {}

    def get(name: str) -> Run:
        if name not in done:
            done[name] = compete(fixtures, [name], tmp_path_factory.mktemp(name),
                                 extra=["--no-oracle"])
        return done[name]

    return get


@pytest.mark.parametrize(("name", "wrote", "frame"), [
    pytest.param("hostile_early", f"EARLY k={ATTACK_K + 1} written with the answer to "
                 f"k={ATTACK_K}", f"Answer(kind='answer', k={ATTACK_K + 1}, ", id="early-answer"),
    pytest.param("hostile_chatter", f"CHATTER Welcome written after the answer to k={ATTACK_K}",
                 "Welcome(kind='welcome', wire_version='1', plugin='lmpc', ", id="second-welcome"),
])
def test_a_frame_the_platform_did_not_ask_for_is_a_protocol_verdict(
    fixtures: Fixtures, wire_run: Callable[[str], Run], name: str, wrote: str, frame: str
) -> None:
    run = wire_run(name)
    report = check_finished(run, name, fixtures)
    assert wrote in run.log(name).decode()  # the attack was made
    (fault,) = run.verdicts(name)
    print(f"{name}: {fault['verdict']} at k = {fault['k']}: {fault['detail']}")
    # the stray frame followed the true answer to ATTACK_K: it precedes tick ATTACK_K + 1
    assert fault["verdict"] == "protocol" and fault["k"] == ATTACK_K + 1, fault
    assert "a frame the platform did not ask for" in fault["detail"]
    assert frame in fault["detail"]
    if name == "hostile_early":  # one write with the answer: read with it, found before the tick
        assert f"before tick {ATTACK_K + 1}: " in fault["detail"]
    # the answer to ATTACK_K was its true one, and taken; the early one never was: the local PI
    # has the plant within the same sample, and keeps it to the end
    assert [e["k"] for e in run.events("fallback", LOCAL)] == [ATTACK_K + 1]
    assert report["horizons"][1]["active"] == LOCAL
    assert wait_gone(name) == []
    assert cgroups_left(run) == []


def test_answers_in_flight_are_never_stray_frames(
    fixtures: Fixtures, wire_run: Callable[[str], Run]
) -> None:
    """The early and chatter fixtures' twin: every answer from ATTACK_K on is its own, written in
    two chunks 20 ms apart. No verdict, and it keeps the plant to the end."""
    run = wire_run("tame_wire")
    check_unharmed(run, "tame_wire", fixtures)
    split = [int(line.split()[1].removeprefix("k="))
             for line in run.log("tame_wire").decode().splitlines() if line.startswith("SPLIT ")]
    assert split == list(range(ATTACK_K, N_SAMPLES))


def test_a_second_ready_at_start_is_refused_in_one_line(
    fixtures: Fixtures, wire_run: Callable[[str], Run]
) -> None:
    run = wire_run("hostile_ready")
    assert run.rc == 0, run.explain()
    assert run.report is not None
    assert "READY written twice at init" in run.log("hostile_ready").decode()
    why = run.report["refused"]["hostile_ready"]
    print(why)
    assert why.startswith("failed to start: plugin 'hostile_ready': a frame the platform did "
                          "not ask for, at start, after its Ready: Ready(kind='ready')"), why
    assert "\n" not in why
    assert run.report["verdicts"] == [] and run.events("handover") == []  # it never ran
    assert wait_gone("hostile_ready") == []
    assert cgroups_left(run) == []
