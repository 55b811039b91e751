"""Sharing the calibrated model with the vendors (``[selector] vendor_model``,
docs/calibration.md): the spec of a model with the site's gains, the gains of every horizon in
the ledger, and a later run's vendors handed the model the last calibrated run ended with."""

from __future__ import annotations

import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from cloudapc.ledger import Ledger, VendorEntry
from cloudapc.market import InProcessSession
from cloudapc.market.scaling import ScaledInProcessSession, VendorScaling
from cloudapc.model import SURGE_TANK
from cloudapc.model.spec import plant_spec
from cloudapc.protocol import Observation, PlantSpec
from cloudapc.report import report
from cloudapc.runtime import Competition, HorizonRecord, close_sessions, compete, run
from cloudapc.runtime.competition import SHARE_STD, VendorModel, vendor_model
from cloudapc.runtime.sessions import scenario_spec
from cloudapc.scenarios import Scenario, ScenarioError, parse_scenario
from cloudapc.sdk import SpecArrays
from cloudapc.site import LOCAL_PI_NAME, LocalPI

DATA = Path(__file__).resolve().parents[1] / "data"
BASE = 'name = "x"\nplant = "surge-tank"\nduration_h = 1.0\nhorizon_h = 0.5\n'
W_E = (0.01, 1.0)


def test_the_calibrated_spec_is_the_model_with_the_gains_at_its_own_equilibrium() -> None:
    nominal = plant_spec(SURGE_TANK, W_E)
    spec = plant_spec(SURGE_TANK, W_E, gains={"q_w": 1.1})
    a, b = SpecArrays.of(nominal), SpecArrays.of(spec)
    assert np.allclose(b.u0, a.u0 / [1.0, 1.1])
    assert [s.nominal for s in spec.inputs] == pytest.approx(b.u0.tolist())
    assert [(s.min, s.max) for s in spec.inputs] == [(s.min, s.max) for s in nominal.inputs]
    # the nonlinear model vendors compute with receives 1.1 times the water flow ...
    f = ca.Function.deserialize(spec.nonlinear.function)
    g = ca.Function.deserialize(nominal.nonlinear.function)
    x, d = a.x0.tolist(), a.d0.tolist()
    u = [600.0, 150.0]
    assert np.allclose(np.array(f(x, u, d)), np.array(g(x, [600.0, 165.0], d)))
    # ... and its linear model is taken where it is at rest
    assert np.allclose(np.array(f(b.x0, b.u0, spec.linear.d0)), 0.0, atol=1e-9)
    assert np.allclose(b.B[:, 1], a.B[:, 1] * 1.1, rtol=0.05)
    gains = {p.name: p.value for p in spec.parameters if p.name.startswith("gain_")}
    assert gains == {"gain_q_w": 1.1}
    assert not any(p.name.startswith("gain_") for p in nominal.parameters)


def test_a_gain_of_no_input_or_a_mismatched_model_is_refused() -> None:
    with pytest.raises(ValueError, match="no input q_x"):
        plant_spec(SURGE_TANK, W_E, gains={"q_x": 1.1})
    with pytest.raises(ValueError, match="positive"):
        plant_spec(SURGE_TANK, W_E, gains={"q_w": 0.0})
    with pytest.raises(ValueError, match="nominal model"):
        plant_spec(SURGE_TANK.with_input_gains([1.0, 1.1]), W_E)


def test_the_setting_is_nominal_by_default_and_calibrated_needs_calibration() -> None:
    assert parse_scenario(BASE).selector.vendor_model == "nominal"
    with pytest.raises(ScenarioError, match="needs calibrate = true"):
        parse_scenario(BASE + '[selector]\nvendor_model = "calibrated"\n')
    sc = parse_scenario(BASE + '[selector]\ncalibrate = true\nvendor_model = "calibrated"\n')
    assert sc.selector.vendor_model == "calibrated"


def _record(led: Ledger, sc: Scenario, gains: list[dict[str, tuple[float, float]] | None],
            status: str | None = "finished") -> int:
    """A run of ``sc`` whose horizons end with ``gains`` (None: not calibrated), ended with
    ``status`` (None: never ended, as a killed run)."""
    rec = led.begin_run(sc, [VendorEntry(name="local-pi", signature_status="site")])
    for i, g in enumerate(gains):
        rec.horizon(HorizonRecord(i, 0.5 * i, 0.5 * (i + 1), "local-pi", {}, "local-pi",
                                  gains=g), [], [], {})
    if status is not None:
        rec.end(status)
    return rec.run_id


def test_the_ledger_gives_the_last_horizon_of_the_latest_finished_calibrated_run(
        tmp_path: Path) -> None:
    a = parse_scenario(BASE)
    b = parse_scenario(BASE.replace('"x"', '"y"'))
    with Ledger(tmp_path / "l.db") as led:
        assert led.calibrated_gains("x", "surge-tank") is None
        first = _record(led, a, [{"q_i": (1.0, 0.1), "q_w": (1.05, 0.02)},
                                 {"q_i": (1.0, 0.01), "q_w": (1.09, 0.001)}])
        _record(led, b, [{"q_i": (0.9, 0.01), "q_w": (1.3, 0.001)}])  # another site's
        _record(led, a, [None, None])  # a later run of x that did not calibrate
        _record(led, a, [{"q_i": (1.0, 0.001), "q_w": (1.5, 0.001)}], status="failed")
        _record(led, a, [{"q_i": (1.0, 0.001), "q_w": (1.6, 0.001)}], status=None)  # killed
        got = led.calibrated_gains("x", "surge-tank")
        assert got is not None
        assert (got.run_id, got.horizon) == (first, 1)
        assert got.gains == {"q_i": 1.0, "q_w": 1.09}
        assert got.std == {"q_i": 0.01, "q_w": 0.001}
        assert led.calibrated_gains("x", "other-plant") is None
        assert led.verify()[0].ok


def test_only_gains_known_well_enough_and_that_fit_the_model_are_shared(tmp_path: Path) -> None:
    sc = parse_scenario(BASE + '[selector]\ncalibrate = true\nvendor_model = "calibrated"\n')
    with Ledger(tmp_path / "l.db") as led:
        run = _record(led, sc, [{"q_i": (0.97, 0.05), "q_w": (1.1, 0.001)}])
        vm, spec = vendor_model(sc, led)
        assert vm.gains == {"q_w": 1.1} and vm.source is not None and vm.source.run_id == run
        assert f"q_i not known to within {SHARE_STD:g} in run {run}" in vm.why
        assert {p.name: p.value for p in spec.parameters}["gain_q_w"] == 1.1
        assert "gain_q_i" not in {p.name for p in spec.parameters}
        _record(led, sc, [{"q_x": (1.2, 0.001)}])  # an input the plant no longer has
        vm, spec = vendor_model(sc, led)
        assert vm.gains is None and "gains do not fit" in vm.why and "no input q_x" in vm.why
        assert spec == scenario_spec(sc)
        assert vm.line() is not None and vm.line().startswith("vendors were given the nominal")
    assert vendor_model(parse_scenario(BASE), None) == (VendorModel("nominal"),
                                                        scenario_spec(parse_scenario(BASE)))


class _Restarted(LocalPI):
    """The site's PI as a vendor that crashes once at sample 60; every spec it is given kept."""

    specs: list[PlantSpec] = []

    def init(self, spec: PlantSpec) -> None:
        super().init(spec)
        type(self).specs.append(spec)

    def step(self, obs: Observation):  # type: ignore[no-untyped-def]
        if obs.k == 60 and len(type(self).specs) == 1:
            raise RuntimeError("crashed once")
        return super().step(obs)


@pytest.mark.parametrize("scaled", [False, True])
def test_a_restarted_vendor_gets_the_spec_it_was_started_with(scaled: bool) -> None:
    """After its fault the vendor is restarted on the calibrated spec again (scaled, too: a
    scaling made for that spec refuses any other, which would retire it)."""
    sc = parse_scenario((DATA / "short.toml").read_text() + "\n[selector]\noracle = false\n")
    spec = scenario_spec(sc, {"q_w": 1.1})
    made = type("Restarted", (_Restarted,), {"specs": []})
    vendor = (ScaledInProcessSession(VendorScaling.of(spec), "crashy", made, 2) if scaled
              else InProcessSession("crashy", made, 2))
    sessions = [InProcessSession(LOCAL_PI_NAME, LocalPI, 2, hosting="site"), vendor]
    for s in sessions:
        s.start(spec)
    try:
        r = run(sc, sessions, initial="crashy", compete=False, spec=spec)
    finally:
        close_sessions(sessions)
    assert r.count("fault") == 1 and r.count("restart") == 1 and r.count("retired") == 0
    assert len(made.specs) == 2 and made.specs[1] == made.specs[0]
    if not scaled:
        assert {p.name: p.value for p in made.specs[1].parameters}["gain_q_w"] == 1.1


@pytest.fixture(scope="module")
def shared(tmp_path_factory: pytest.TempPathFactory) -> tuple[Competition, Competition, Path]:
    """The 1 h scenario twice into one ledger, calibrating and sharing: the first run's vendors
    get the nominal model, the second's the model the first ended with."""
    path = tmp_path_factory.mktemp("vendor_model") / "ledger.db"
    sc = parse_scenario((DATA / "short.toml").read_text()
                        + '\n[selector]\ncalibrate = true\nvendor_model = "calibrated"\n')
    with Ledger(path) as led:
        first = compete(sc, ["lmpc"], alone=False, ledger=led)
        second = compete(sc, ["lmpc"], alone=False, ledger=led)
    return first, second, path


def test_a_later_run_hands_its_vendors_the_model_the_last_calibrated_run_ended_with(
        shared: tuple[Competition, Competition, Path]) -> None:
    first, second, path = shared
    assert first.vendor_model.gains is None
    assert "no finished calibrated run of short yet" in first.vendor_model.why
    assert second.vendor_model.source is not None
    assert second.vendor_model.source.run_id == first.run_id
    g = second.vendor_model.gains
    assert g is not None and g["q_w"] == pytest.approx(1.1, abs=2e-3)
    assert g == pytest.approx(dict(zip(["q_i", "q_w"], first.platform.gains[-1].tolist(),
                                       strict=True)))
    line = second.vendor_model.line()
    assert line is not None and line.startswith("vendors were given the calibrated model (q_i")
    assert report(second)["vendor_model"]["given"] == "calibrated"
    with Ledger(path, readonly=True) as led:
        settings = {r["id"]: json.loads(r["settings"])["vendor_model"]
                    for r in led.rows("SELECT id, settings FROM runs")}
        assert settings[first.run_id]["given"] == "nominal"
        assert settings[second.run_id] == second.vendor_model.as_json()
        rows = led.rows("SELECT run_id, horizon, input FROM calibration ORDER BY seq")
        assert len(rows) == 2 * 2 * 2  # two runs, two horizons, two inputs
        assert led.verify()[0].ok


def test_only_the_vendors_model_changes(shared: tuple[Competition, Competition, Path]) -> None:
    """Over the first horizon (the local PI holds the plant in both runs) the site, its
    observer and so the local PI's shadow are the same bit for bit; the vendor, computing on
    another model, moves otherwise."""
    first, second, _ = shared
    n = first.platform.scenario.horizon_samples
    a, b = first.platform, second.platform
    assert np.array_equal(a.y[:n + 1], b.y[:n + 1])
    assert np.array_equal(a.shadow_u["local-pi"][:n], b.shadow_u["local-pi"][:n])
    assert not np.allclose(a.shadow_u["lmpc"][:n], b.shadow_u["lmpc"][:n], rtol=0, atol=1e-6)
