"""Trace files: checked against the scenario's plant and horizon with the scenario schema's own
rules, and every bad one refused with one line naming the file and the key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from predict_support import CASE_TRACE, SHORT_TRACE, cli, one_line_error, scenario

from cloudapc.cli import main
from cloudapc.predict import TraceError, load_trace, parse_trace, trace_of
from cloudapc.scenarios import load_scenario


def test_the_case_study_trace_is_the_case_study_s_own_r_and_d() -> None:
    case = load_scenario()
    plan = load_trace(CASE_TRACE, case)
    assert plan.scenario.model_dump(include={"duration_h", "setpoints", "disturbances"}) == \
        trace_of(case).model_dump(include={"duration_h", "setpoints", "disturbances"})
    np.testing.assert_array_equal(plan.scenario.disturbance_samples(), case.disturbance_samples())
    np.testing.assert_array_equal(plan.scenario.setpoint_samples(), case.setpoint_samples())


def test_the_plan_takes_plant_horizon_and_policy_from_the_scenario_and_no_real_plant() -> None:
    base = scenario("index = 'sse_du'\nW_u = [1e-4, 2e-4]\nmax_price = 6.0")
    plan = load_trace(SHORT_TRACE, base)
    s = plan.scenario
    assert (plan.name, s.duration_h, s.horizon_h, s.plant) == ("short-trace", 1.0, 0.5,
                                                                "surge-tank")
    assert s.selector == base.selector and s.site == base.site
    assert base.mismatch == {"q_w": 1.1} and s.mismatch == {} and s.input_gains() == (1.0, 1.0)
    assert s.setpoints["rho"] == [(0.0, 1.40), (0.5, 1.43)] and "v" not in s.setpoints


def test_a_nameless_trace_is_named_after_its_file(tmp_path: Path) -> None:
    f = tmp_path / "next-shift.toml"
    f.write_text("duration_h = 0.5\n")
    plan = load_trace(f, scenario())
    assert plan.name == "next-shift"
    assert plan.scenario.n_samples == 250


BAD = [
    ("duration_h = 1.0\nbogus = 1\n", "bogus: unknown key"),
    ("duration_h = 1.0\n[mismatch]\nq_w = 1.1\n", "mismatch: unknown key"),
    ("name = 'x'\n", "duration_h: Field required"),
    ("duration_h = true\n", "duration_h: a number is needed, not true/false"),
    ("duration_h = 0.7\n", "duration_h = 0.7 is not a whole number of horizons of 0.5"),
    ("duration_h = 1.0\n[setpoints]\nrho = [[0.0, 1.7]]\n",
     "setpoints.rho: 1.7 at t = 0.0 lies outside the plant's bounds"),
    ("duration_h = 1.0\n[setpoints]\nlevel = [[0.0, 10.0]]\n", "setpoints: plant 'surge-tank' "
     "has no signal 'level'"),
    ("duration_h = 1.0\n[disturbances]\nrho_i = [[0.0, 1.5], [0.8, 1.6], [0.4, 1.5]]\n",
     "disturbances: trace 'rho_i' is not sorted in time"),
    ("duration_h = 1.0\n[disturbances]\nrho_i = [[0.5, 1.5]]\n",
     "trace 'rho_i' must start at time 0.0"),
    ("duration_h = 1.0\n[setpoints]\nv = [[0.0, 'ten']]\n", "setpoints.v.0.1"),
    ("duration_h = [\n", "not valid TOML"),
]


@pytest.mark.parametrize(("text", "needle"), BAD)
def test_a_bad_trace_is_one_line_naming_the_file_and_the_key(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, needle: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(TraceError, match="^" + str(f)):
        parse_trace(text, scenario(), str(f))
    rc = main(["compete", "--predict", str(f), "--no-ledger", "--skip-conformance"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert err.startswith(f"cloudapc-market: error: {f}: ") and needle in err, err


def test_a_missing_trace_file_from_the_real_command(tmp_path: Path) -> None:
    one_line_error(cli("compete", "--predict", tmp_path / "nope.toml", "--no-ledger"),
                   str(tmp_path / "nope.toml"), "no such trace file")


def test_a_trace_that_is_a_folder_or_a_plot_request(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compete", "--predict", str(tmp_path), "--no-ledger"]) == 2
    assert "is a directory" in capsys.readouterr().err
    assert main(["compete", "--predict", str(SHORT_TRACE), "--plot", str(tmp_path)]) == 2
    assert "drop --plot" in capsys.readouterr().err
