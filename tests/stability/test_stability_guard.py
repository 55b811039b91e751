"""The stability guard (issue 7, seed 3.6): the interval between handovers held against the
slowest admitted closed loop's settling time; a horizon too short refused before anything runs,
the case study admitted, and a run without the checks marked as not checked."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cloudapc.conformance import (
    K_DWELL,
    Harness,
    Loop,
    SwitchingTooFast,
    Target,
    assess,
    guard_horizon,
    measure_loops,
    switching_interval,
)
from cloudapc.conformance.guard import local_pi_loops
from cloudapc.ledger import Ledger
from cloudapc.market import find_plugin
from cloudapc.model import get_plant
from cloudapc.runtime import compete
from cloudapc.scenarios import ScenarioError, load_scenario, parse_scenario
from cloudapc.scenarios.schema import DEFAULT_W_E

DATA = Path(__file__).resolve().parents[1] / "data"
#: ``short.toml`` (1 h) with horizons of 5 samples: far shorter than any loop settles
FAST = (DATA / "short.toml").read_text().replace("horizon_h = 0.5", "horizon_h = 0.01")

PI = (Loop("v", 0.078, 41.1), Loop("rho", 0.064, 35.8))


@pytest.mark.parametrize(("horizon", "dwell", "interval"), [
    (0.5, 0.0, 0.5), (0.5, 0.3, 0.5), (0.5, 0.5, 0.5), (0.5, 0.6, 1.0), (0.5, 1.0, 1.0),
    (0.01, 0.2, 0.2), (0.01, 0.205, 0.21), (0.002, 0.1, 0.1),
])
def test_the_switching_interval_is_the_dwell_rounded_up_to_whole_horizons(
        horizon: float, dwell: float, interval: float) -> None:
    assert switching_interval(horizon, dwell) == pytest.approx(interval)


def test_the_local_pi_is_measured_as_a_vendor_is() -> None:
    """The seed's PI (eq. controller_3) on the nominal surge tank: the figures the docs give."""
    loops = local_pi_loops("surge-tank")
    assert [lp.output for lp in loops] == ["v", "rho"]
    for got, want in zip(loops, PI, strict=True):
        assert got.settling == pytest.approx(want.settling, abs=0.004), loops
        assert got.bandwidth == pytest.approx(want.bandwidth, rel=0.02), loops
    # the same function the kit's bandwidth check runs, on a harness of its own
    model = get_plant("surge-tank")
    h = Harness(Target("local-pi", None), model, W_e=DEFAULT_W_E["surge-tank"])
    try:
        assert measure_loops(h) == loops
    finally:
        h.close()


def test_a_horizon_shorter_than_twice_the_slowest_settling_is_refused() -> None:
    fast = (Loop("v", 0.03, 100.0), Loop("rho", 0.02, 140.0))
    found = assess({"local-pi": PI, "acme": fast}, horizon_h=0.1, min_dwell_h=0.0)
    assert not found.ok and found.checked
    assert found.slowest is not None and (found.slowest.controller, found.slowest.output) == (
        "local-pi", "v")
    assert found.required == pytest.approx(K_DWELL * 0.078)
    assert found.detail == (
        "switching too fast for the slowest closed loop: handovers may come as little as 0.1 h "
        "apart (horizon_h = 0.1, site.min_dwell_h = 0), but local-pi on v settles in 0.078 h "
        "(2 % band) and handovers must be at least 2 x that = 0.156 h apart "
        "(docs/stability.md); raise horizon_h or site.min_dwell_h to at least 0.156")
    # the site's dwell makes the same horizon admissible: 0.1 h horizons, 0.2 h dwell
    dwelt = assess({"local-pi": PI, "acme": fast}, horizon_h=0.1, min_dwell_h=0.2)
    assert dwelt.ok and dwelt.interval == pytest.approx(0.2)
    assert dwelt.detail.startswith("stability guard passed: handovers come at least 0.2 h apart")


def test_a_slow_vendor_sets_the_interval_and_one_that_never_settles_is_refused() -> None:
    slow = (Loop("v", 0.3, 20.5), Loop("rho", 0.1, 30.0))
    found = assess({"local-pi": PI, "slowco": slow}, horizon_h=0.5, min_dwell_h=0.0)
    assert not found.ok and found.slowest is not None
    assert found.slowest.controller == "slowco"
    assert "slowco on v settles in 0.3 h" in found.detail
    unsettled = assess({"local-pi": PI, "drifter": (Loop("v", None, 25.0),)}, 0.5, 1.0)
    assert not unsettled.ok and unsettled.margin == 0.0  # no interval is long enough
    assert "the closed loop of drifter on v did not settle within 0.9 h" in unsettled.detail
    assert "run without drifter" in unsettled.detail
    json.dumps(unsettled.as_json(), allow_nan=False)  # no infinity in the report
    blank = assess({"local-pi": PI, "ghost": ()}, 0.5, 0.0)
    assert not blank.ok and "ghost has no measured closed loop" in blank.detail


def test_the_case_study_is_admitted_with_the_reference_vendors_figures() -> None:
    """The three reference vendors measured through the production sandbox; the case study's
    0.5 h horizons against them and the local PI."""
    model = get_plant("surge-tank")
    vendors = {}
    for name in ("inverse", "lmpc", "nmpc"):
        h = Harness(Target(name, find_plugin(name)), model, W_e=DEFAULT_W_E["surge-tank"])
        try:
            vendors[name] = measure_loops(h)
        finally:
            h.close()
    for name, loops in vendors.items():  # each faster than the local PI, and than the minimum
        assert all(lp.bandwidth >= model.min_bandwidth for lp in loops), (name, loops)
        assert all(lp.settling is not None and lp.settling < 0.078 for lp in loops), (
            name, loops)
    found = guard_horizon(load_scenario(), vendors)
    assert found.ok and found.slowest is not None
    assert (found.slowest.controller, found.slowest.output) == ("local-pi", "v")
    assert found.margin is not None and found.margin > 3.0, found.detail
    assert set(found.loops) == {"local-pi", "inverse", "lmpc", "nmpc"}


def test_compete_refuses_a_too_short_horizon_before_anything_runs(tmp_path: Path) -> None:
    scenario = parse_scenario(FAST, "fast.toml")
    with Ledger(tmp_path / "l.db") as ledger:
        with pytest.raises(SwitchingTooFast) as err:
            compete(scenario, [], alone=False, ledger=ledger, conformance=True)
        assert isinstance(err.value, ScenarioError)  # the scenario is what must change
        assert ledger.rows("SELECT id FROM runs") == []
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith("scenario 'short': switching too fast for the slowest closed "
                              "loop: handovers may come as little as 0.01 h apart")
    assert "local-pi on v settles in 0.078 h" in message
    assert message.endswith("raise horizon_h or site.min_dwell_h to at least 0.156")
    # the site's dwell setting admits it
    dwelt = parse_scenario(FAST + "\n[site]\nmin_dwell_h = 0.2\n", "dwelt.toml")
    c = compete(dwelt, [], alone=False, conformance=True)
    assert c.stability.ok and c.stability.interval == pytest.approx(0.2)


def test_without_the_checks_the_guard_is_marked_not_checked(tmp_path: Path) -> None:
    scenario = parse_scenario(FAST, "fast.toml")
    with Ledger(tmp_path / "l.db") as ledger:
        c = compete(scenario, [], alone=False, ledger=ledger, conformance=False)
        settings = json.loads(ledger.rows("SELECT settings FROM runs")[0]["settings"])
    assert not c.stability.checked and not c.stability.ok
    assert c.stability.detail.startswith("stability guard NOT CHECKED (no conformance checks, "
                                         "--skip-conformance)")
    assert settings["stability"]["checked"] is False
    assert settings["stability"]["detail"] == c.stability.detail


def test_the_cli_says_it_in_one_line(tmp_path: Path) -> None:
    path = tmp_path / "fast.toml"
    path.write_text(FAST)
    done = subprocess.run([sys.executable, "-m", "cloudapc.cli", "compete", "--scenario",
                           str(path), "--controllers", "local-pi", "--no-alone", "--ledger",
                           str(tmp_path / "l.db")], capture_output=True, text=True, timeout=300,
                          cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert lines[0].startswith("cloudapc-market: error: scenario 'short': switching too fast "
                               "for the slowest closed loop"), lines[0]
    assert "raise horizon_h or site.min_dwell_h to at least 0.156" in lines[0]
