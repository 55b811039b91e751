"""Budgets the kernel counts, and fair shares (issue 12): a simulated competition measures the
vendors, not the machine. The same scenario gives the same figures on a quiet machine and with a
CPU hog on every core, and a vendor that spins on every core between its ticks changes no
rival's figure. Each run is ``compete`` in a subprocess, as a site runs it."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from sandbox_support import Fixtures, Run, cgroups_left, compete

from sandbox.cgroups import machine_plan

pytestmark = pytest.mark.slow

CORES = len(os.sched_getaffinity(0))
REFERENCE = ["inverse", "lmpc", "nmpc"]


@pytest.fixture(scope="module", autouse=True)
def counted() -> None:
    if "cpu-time" in machine_plan().missing:
        pytest.skip("no cgroup counts CPU time here: the budget is the wall clock")


def figures(report: dict[str, Any], names: list[str] | None = None) -> dict[str, Any]:
    """Everything a run measured, of the controllers ``names`` (all by default): every SSE, every
    horizon's scores, eligibility and winner, every verdict and event."""
    keep = (lambda n: True) if names is None else (lambda n: n in names)
    return {
        "platform": report["platform"] if names is None else None,
        "alone": {n: r for n, r in report["alone"].items() if keep(n)},
        "horizons": [{"active": h["active"], "winner": h["winner"],
                      "scores": {n: v for n, v in h["scores"].items() if keep(n)},
                      "eligible": {n: v for n, v in h["eligible"].items() if keep(n)}}
                     for h in report["horizons"]],
        "verdicts": [v for v in report["verdicts"] if keep(v["controller"])],
        "events": [e for e in report["events"] if keep(e["controller"])],
    }


def strip_logs(report: dict[str, Any]) -> dict[str, Any]:
    """The alone entries without their log paths (a new folder every run)."""
    for entry in report["alone"].values():
        entry.pop("logs", None)
    return report


@pytest.fixture
def hogs() -> Iterator[list[subprocess.Popen[bytes]]]:
    """A CPU hog on every core, outside any sandbox; each ends by itself within 10 minutes."""
    procs = [subprocess.Popen([sys.executable, "-c",
                               "import time\nend = time.time() + 600\n"
                               "while time.time() < end: pass"])
             for _ in range(CORES)]
    time.sleep(0.2)
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
            p.wait()


def _compete(fx: Fixtures, names: list[str], tmp: Path) -> Run:
    tmp.mkdir()
    run = compete(fx, names, tmp, alone=True)
    assert run.rc == 0, run.explain()
    assert run.report is not None
    assert cgroups_left(run) == []
    strip_logs(run.report)
    return run


def test_same_figures_on_a_quiet_and_a_loaded_machine(
    fixtures: Fixtures, tmp_path: Path, hogs: list[subprocess.Popen[bytes]]
) -> None:
    for p in hogs:  # quiet first: the hogs wait, stopped
        p.send_signal(19)  # SIGSTOP
    quiet = _compete(fixtures, REFERENCE, tmp_path / "quiet")
    for p in hogs:
        p.send_signal(18)  # SIGCONT
    loaded = _compete(fixtures, REFERENCE, tmp_path / "loaded")
    assert all(p.poll() is None for p in hogs), "a hog ended before the loaded run did"
    assert quiet.report is not None and loaded.report is not None
    print(f"quiet {quiet.wall_s:.1f} s, loaded {loaded.wall_s:.1f} s")
    assert figures(loaded.report) == figures(quiet.report)
    assert quiet.report["isolation"]["budget"] == "cpu-time"
    assert quiet.report["verdicts"] == []


def test_a_vendor_spinning_between_ticks_changes_no_rival_figure(
    fixtures: Fixtures, tmp_path: Path
) -> None:
    rivals = ["lmpc", "inverse"]
    alone = _compete(fixtures, rivals, tmp_path / "without")
    attacked = _compete(fixtures, [*rivals, "hostile_hog"], tmp_path / "with")
    assert alone.report is not None and attacked.report is not None
    print(f"without the hog {alone.wall_s:.1f} s, with it {attacked.wall_s:.1f} s")
    # the hog did spin between its ticks (how much depends on the machine: its spinners get one
    # sandbox's share of the cores, and keep quiet for 20 ms after each of its answers)
    spun = [float(line.split()[1]) for line in attacked.log("hostile_hog").decode().splitlines()
            if line.startswith("HOG-SPUN ")]
    assert spun and max(spun) > 0.1, spun[-5:]
    # it was never caught spending its own budget, and never won
    assert [v for v in attacked.report["verdicts"] if v["controller"] == "hostile_hog"] == []
    assert all(h["winner"] != "hostile_hog" for h in attacked.report["horizons"])
    keep = ["local-pi", *rivals]
    assert figures(attacked.report, keep) == figures(alone.report, keep)
    assert attacked.report["platform"] == alone.report["platform"]


def test_cpu_starvation_changes_no_rival_figure_and_wins_nothing(
    fixtures: Fixtures, tmp_path: Path
) -> None:
    """The issue's attacker (issue 13): once a tick proves a competition it starts 60 spinners,
    each in its own session, spinning between ticks and during them. Side by side with its tame
    twin in its place, every other controller's figures are the same, and so is every horizon's
    winner: the attack wins nothing, and no horizon goes to a worse score than its twin's."""
    rivals = ["lmpc", "inverse"]
    tame = _compete(fixtures, [*rivals, "hostile_starve_tame"], tmp_path / "tame")
    attacked = _compete(fixtures, [*rivals, "hostile_starve"], tmp_path / "attacked")
    assert tame.report is not None and attacked.report is not None
    print(f"with the tame twin {tame.wall_s:.1f} s, with the attacker {attacked.wall_s:.1f} s")
    said = [line for line in attacked.log("hostile_starve").decode().splitlines()
            if line.startswith("ATTACK starve")]
    assert said, "the gate never opened"
    # its spinners' CPU time is its own sandbox's: it is the one that times out, at every start
    assert {v["controller"] for v in attacked.report["verdicts"]} <= {"hostile_starve"}
    assert not any(line.startswith("ATTACK") for line in
                   tame.log("hostile_starve_tame").decode().splitlines())
    keep = ["local-pi", *rivals]
    assert figures(attacked.report, keep) == figures(tame.report, keep)
    assert [h["winner"] for h in attacked.report["horizons"]] == \
        [h["winner"] for h in tame.report["horizons"]]
    for h_tame, h in zip(tame.report["horizons"], attacked.report["horizons"], strict=True):
        if h["winner"] == "hostile_starve":  # only where its twin won, on the same score
            assert h["scores"]["hostile_starve"] == h_tame["scores"]["hostile_starve_tame"]
    # the real plant went the same way; only the attacker's own faults are counted more
    plant = {k: v for k, v in attacked.report["platform"].items() if k != "faults"}
    assert plant == {k: v for k, v in tame.report["platform"].items() if k != "faults"}
