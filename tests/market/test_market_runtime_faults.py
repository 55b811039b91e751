"""Hostile controllers in the competition loop (cloudapc.runtime.run).

Any fault of the active controller hands the plant to the local PI within the same sample; the
fault is an event carrying its verdict; the faulty vendor gets no more ticks for the rest of the
horizon, is restarted at the horizon's end (a fresh instance, initialised again) and retired
once it has used ``site.max_restarts`` restarts. The safety layer clamps every real move; a
controller ignoring the rate limits is never selected.
"""

from __future__ import annotations

import numpy as np
import pytest

from cloudapc.market import InProcessSession, Session
from cloudapc.protocol import Controller, ControllerInfo
from cloudapc.runtime import run, scenario_spec
from cloudapc.scenarios import parse_scenario
from cloudapc.site import LOCAL_PI_NAME, LocalPI

TOML = """
name = "hostile-vendors"
plant = "surge-tank"
duration_h = {duration}
horizon_h = 0.5

[mismatch]
q_w = 1.1

[disturbances]
rho_i = [[0.0, 1.5], [0.05, 1.6]]
"""
SCENARIO = parse_scenario(TOML.format(duration=1.0), "test_market_runtime_faults")
SPEC = scenario_spec(SCENARIO)
N = SCENARIO.n_samples                     # 500
NE = SCENARIO.horizon_samples              # 250
U_MIN = np.array([300.0, 0.0])
U_MAX = np.array([1200.0, 750.0])
RATE = np.array([100.0, 100.0])
TOL = 1e-9 * 900                           # the safety layer's own relative tolerance
FAULT_K = 60                               # the hostile controllers misbehave from here


def _scenario_with_restarts(max_restarts: int):
    """Three horizons, and the site's restart budget set to ``max_restarts``."""
    text = TOML.format(duration=1.5) + f"\n[site]\nmax_restarts = {max_restarts}\n"
    return parse_scenario(text, "test_market_runtime_faults_restarts")


def _info(name: str) -> ControllerInfo:
    return ControllerInfo(name=name, version="0.0.1", vendor="Hostile Ltd", price=1.0)


class Hostile(Controller):
    """Holds the applied input (a valid, if lazy, move) until ``FAULT_K``, then ``bad(obs)``.

    Every instance is numbered, and the class logs ``("new", n)``, ``("init", n)`` and
    ``(verb, n, k)`` for every call: :func:`_counted` gives each run a fresh subclass.
    """

    info = _info("bad")
    made = 0
    log: list[tuple] = []

    def __init__(self) -> None:
        cls = type(self)
        cls.made += 1
        self.serial = cls.made
        cls.log.append(("new", self.serial))

    def _seen(self, verb: str, obs) -> None:
        type(self).log.append((verb, self.serial, obs.k))

    def init(self, spec):
        self.spec = spec
        type(self).log.append(("init", self.serial))

    def bad(self, obs):
        raise NotImplementedError

    def shadow_step(self, obs):
        self._seen("shadow_step", obs)
        return list(obs.u_prev) if obs.k < FAULT_K else self.bad(obs)

    def step(self, obs):
        self._seen("step", obs)
        return list(obs.u_prev) if obs.k < FAULT_K else self.bad(obs)

    def observe(self, obs):
        self._seen("observe", obs)

    def handover(self, obs):
        self._seen("handover", obs)


class RaisesInStep(Hostile):
    def bad(self, obs):
        raise RuntimeError("solver diverged")


class ReturnsNaN(Hostile):
    def bad(self, obs):
        return [float("nan"), obs.u_prev[1]]


class WrongLength(Hostile):
    def bad(self, obs):
        return [obs.u_prev[0]]


class ReturnsString(Hostile):
    def bad(self, obs):
        return "increase water"


class RaisesInHandover(Hostile):
    """Fails at the handover that opens the run: the very first sample."""

    def handover(self, obs):
        super().handover(obs)
        raise RuntimeError("not licensed for this plant")


class _RaisingFloat:
    def __float__(self) -> float:
        raise RuntimeError("no float for you")


class ReturnsUnconvertible(Hostile):
    def bad(self, obs):
        return [_RaisingFloat(), obs.u_prev[1]]


class IgnoresRateLimits(Controller):
    """Always asks for 300 m3/h more of both flows than the input before."""

    info = _info("it")

    def init(self, spec):
        pass

    def shadow_step(self, obs):
        return [v + 300.0 for v in obs.u_prev]

    def step(self, obs):
        return [v + 300.0 for v in obs.u_prev]


def _counted(cls: type[Hostile]) -> type[Hostile]:
    """A subclass of ``cls`` with its own instance count and call log."""
    return type(cls.__name__, (cls,), {"made": 0, "log": []})


def _sessions(name: str, make, scenario=SCENARIO) -> list[Session]:
    out = [InProcessSession(LOCAL_PI_NAME, LocalPI, 2, hosting="site"),
           InProcessSession(name, make, 2)]
    spec = scenario_spec(scenario)
    for s in out:
        s.start(spec)
    return out


def _inits(log) -> list[int]:
    return [e[1] for e in log if e[0] == "init"]


def _ticks(log, serial: int | None = None) -> list[int]:
    """The samples at which the controller was called (once per sample), by any instance or by
    instance ``serial``."""
    ks = [e[2] for e in log if len(e) == 3 and (serial is None or e[1] == serial)]
    return sorted(set(ks))


def _events(result, kind: str, controller: str = "bad") -> list:
    return [e for e in result.events if e.kind == kind and e.controller == controller]


def _check_applied_inputs(result) -> None:
    U = result.u
    assert U.shape == (result.scenario.n_samples, 2)
    assert np.all(np.isfinite(U)) and np.all(np.isfinite(result.y))
    assert np.all(U >= U_MIN - TOL) and np.all(U <= U_MAX + TOL)
    du = np.abs(np.diff(np.vstack([result.scenario.model.u_nominal, U]), axis=0))
    assert np.all(du <= RATE + TOL), du.max(axis=0)


HOSTILE = {
    "raises-in-step": (RaisesInStep, FAULT_K, "crash", "RuntimeError"),
    "returns-nan": (ReturnsNaN, FAULT_K, "non-finite", "non-finite"),
    "wrong-length": (WrongLength, FAULT_K, "shape", "1 values"),
    "returns-string": (ReturnsString, FAULT_K, "protocol", "step returned"),
    "returns-unconvertible": (ReturnsUnconvertible, FAULT_K, "protocol", "other than numbers"),
    "raises-in-handover": (RaisesInHandover, 0, "crash", "handover raised"),
}


@pytest.fixture(scope="module", params=list(HOSTILE), ids=list(HOSTILE))
def fallback_run(request):
    cls, k_fault, verdict, reason = HOSTILE[request.param]
    counted = _counted(cls)
    result = run(SCENARIO, _sessions("bad", counted), initial="bad", compete=False)
    return result, k_fault, verdict, reason, list(counted.log)


def test_the_plant_goes_to_the_local_pi_in_the_sample_of_the_fault(fallback_run):
    result, k_fault, verdict, reason, _ = fallback_run
    faults = _events(result, "fault")
    assert faults, "the hostile controller's fault was not recorded"
    assert [e.k for e in faults] == [k_fault]
    assert faults[0].verdict == verdict, faults[0]
    assert reason in faults[0].detail, faults[0].detail
    assert result.active[:k_fault] == ["bad"] * k_fault
    assert result.active[k_fault] == LOCAL_PI_NAME
    assert result.active[k_fault:] == [LOCAL_PI_NAME] * (N - k_fault)
    fallbacks = [e for e in result.events if e.kind == "fallback"]
    assert [(e.k, e.controller) for e in fallbacks] == [(k_fault, LOCAL_PI_NAME)]
    assert result.hosting == {LOCAL_PI_NAME: "site", "bad": "in-process"}


def test_the_faulty_vendor_is_excluded_for_the_rest_of_the_horizon(fallback_run):
    result, k_fault, _, _, log = fallback_run
    ks = _ticks(log)
    assert [k for k in ks if k < NE] == list(range(k_fault + 1))
    assert [k for k in ks if k >= NE] == list(range(NE, N))  # back, observing, once restarted


def test_the_faulty_vendor_is_restarted_fresh_at_the_horizon_end(fallback_run):
    result, k_fault, _, _, log = fallback_run
    assert [(e.k, e.t) for e in _events(result, "restart")] == [(NE, NE * SCENARIO.model.dt)]
    assert _events(result, "retired") == []
    # a fresh instance was made and initialised: the first served until the fault, the second
    # from the next horizon on, and its init came between the two
    assert _inits(log) == [1, 2]
    assert _ticks(log, 1) == list(range(k_fault + 1))
    assert _ticks(log, 2) == list(range(NE, N))
    init2 = log.index(("init", 2))
    assert all(e[2] <= k_fault for e in log[:init2] if len(e) == 3)
    assert all(e[1] == 2 and e[2] >= NE for e in log[init2 + 1:] if len(e) == 3)
    # not the active controller any more: after its restart it only observes the plant
    assert {e[0] for e in log[init2 + 1:]} == {"observe"}


def test_applied_input_stays_finite_bounded_and_rate_limited(fallback_run):
    result = fallback_run[0]
    _check_applied_inputs(result)
    assert result.count("clamp") == 0


def test_fallback_is_bumpless(fallback_run):
    """The local PI is back-initialised from the applied input: its first move is u(k-1)."""
    result, k_fault = fallback_run[:2]
    before = SCENARIO.model.u_nominal if k_fault == 0 else result.u[k_fault - 1]
    assert np.abs(result.u[k_fault] - before).max() < 1e-6


def test_the_local_pi_brings_the_plant_back(fallback_run):
    result = fallback_run[0]
    e = np.abs(result.y[-1] - result.r[-1])
    assert e[0] < 0.05 and e[1] < 1e-3, e


def test_fallback_in_competition_and_the_faulty_vendor_is_not_reselected():
    counted = _counted(RaisesInStep)
    result = run(SCENARIO, _sessions("bad", counted), initial="bad", compete=True)
    assert result.active[:FAULT_K] == ["bad"] * FAULT_K
    assert result.active[FAULT_K] == LOCAL_PI_NAME
    assert set(result.active[FAULT_K:]) == {LOCAL_PI_NAME}
    fallbacks = [e for e in result.events if e.kind == "fallback"]
    assert [(e.k, e.controller) for e in fallbacks] == [(FAULT_K, LOCAL_PI_NAME)]
    faults = _events(result, "fault")
    # the restarted controller's shadow fails again at the first sample it is ticked
    assert [(e.k, e.verdict) for e in faults] == [(FAULT_K, "crash"), (NE, "crash")]
    assert "solver diverged" in faults[0].detail
    restarts = [e.k for e in _events(result, "restart")]
    assert restarts[0] == NE and all(k % NE == 0 for k in restarts)
    assert _events(result, "retired") == []           # three restarts allowed by default
    assert len(_inits(counted.log)) == 1 + len(restarts)
    assert len(set(_inits(counted.log))) == len(_inits(counted.log))  # fresh instance each time
    for h in result.horizons:
        assert not h.scores["bad"].eligible
        assert "fault" in h.scores["bad"].reason
        assert h.winner == LOCAL_PI_NAME
    assert result.count("handover") == 0
    _check_applied_inputs(result)


def test_a_fault_of_a_shadow_only_vendor_is_no_fallback():
    counted = _counted(RaisesInStep)
    result = run(SCENARIO, _sessions("bad", counted), initial=LOCAL_PI_NAME, compete=True)
    assert set(result.active) == {LOCAL_PI_NAME}
    assert result.count("fallback") == 0
    faults = _events(result, "fault")
    assert [(e.k, e.verdict) for e in faults] == [(FAULT_K, "crash"), (NE, "crash")]
    assert "shadow_step raised RuntimeError" in faults[0].detail
    assert _events(result, "restart")[0].k == NE
    # the shadow input is held while the vendor is excluded
    sh = result.shadow_u["bad"]
    assert np.all(sh[FAULT_K:NE] == sh[FAULT_K - 1])


# -- the restart budget --------------------------------------------------------------------------
@pytest.mark.parametrize("max_restarts", [1, 0])
def test_a_vendor_out_of_restarts_is_retired(max_restarts):
    scenario = _scenario_with_restarts(max_restarts)
    n, ne = scenario.n_samples, scenario.horizon_samples
    assert (n, ne, scenario.site.max_restarts) == (3 * NE, NE, max_restarts)
    counted = _counted(RaisesInStep)
    result = run(scenario, _sessions("bad", counted, scenario), initial="bad", compete=True)

    faults = _events(result, "fault")
    expected_faults = [FAULT_K] + [ne] * max_restarts
    assert [e.k for e in faults] == expected_faults
    assert {e.verdict for e in faults} == {"crash"}
    assert [e.k for e in _events(result, "restart")] == [ne] * max_restarts
    retired = _events(result, "retired")
    retired_at = (max_restarts + 1) * ne
    assert [e.k for e in retired] == [retired_at]
    assert f"{max_restarts} restarts used" in retired[0].detail
    # the fallback still came within the sample of the first fault
    assert [e.k for e in result.events if e.kind == "fallback"] == [FAULT_K]
    assert result.active[FAULT_K:] == [LOCAL_PI_NAME] * (n - FAULT_K)

    # initialised once per start; never ticked again once retired
    assert len(_inits(counted.log)) == 1 + max_restarts
    assert len(set(_inits(counted.log))) == 1 + max_restarts
    ks = _ticks(counted.log)
    assert ks == list(range(FAULT_K + 1)) + [ne] * (max_restarts > 0)
    assert max(ks) < retired_at
    # its shadow input is held from its last fault on, and it is ineligible after retirement
    sh = result.shadow_u["bad"]
    assert np.all(sh[retired_at:] == sh[expected_faults[-1] - 1])
    for h in result.horizons[retired_at // ne:]:
        assert not h.scores["bad"].eligible
        assert "retired" in h.scores["bad"].reason
        assert h.winner == LOCAL_PI_NAME
    _check_applied_inputs(result)
    e = np.abs(result.y[-1] - result.r[-1])
    assert e[0] < 0.05 and e[1] < 1e-3, e


class InitFailsOnRestart(RaisesInStep):
    """Starts once; refuses the plant spec at every later start."""

    def init(self, spec):
        super().init(spec)
        if len(_inits(type(self).log)) > 1:
            raise RuntimeError("licence already in use")


def test_a_vendor_that_cannot_be_restarted_is_retired():
    counted = _counted(InitFailsOnRestart)
    result = run(SCENARIO, _sessions("bad", counted), initial="bad", compete=True)
    assert [e.k for e in _events(result, "fault")] == [FAULT_K]
    assert _events(result, "restart") == []
    retired = _events(result, "retired")
    assert [e.k for e in retired] == [NE]
    assert "bad" in retired[0].detail and "licence already in use" in retired[0].detail
    assert _ticks(counted.log) == list(range(FAULT_K + 1))
    assert result.active[FAULT_K:] == [LOCAL_PI_NAME] * (N - FAULT_K)
    _check_applied_inputs(result)


class ConstructorFailsOnRestart(RaisesInStep):
    """Its first instance works; making a second one (for the restart) raises."""

    def __init__(self) -> None:
        super().__init__()
        if self.serial > 1:
            raise RuntimeError("licence already in use")


def test_a_vendor_whose_fresh_instance_cannot_be_made_is_retired():
    counted = _counted(ConstructorFailsOnRestart)
    result = run(SCENARIO, _sessions("bad", counted), initial="bad", compete=True)
    assert result.active[FAULT_K] == LOCAL_PI_NAME
    retired = _events(result, "retired")
    assert [e.k for e in retired] == [NE]
    assert "bad" in retired[0].detail and "licence already in use" in retired[0].detail
    _check_applied_inputs(result)


# -- a controller that ignores the rate limits -------------------------------------------------
@pytest.fixture(scope="module")
def competing_with_it():
    return run(SCENARIO, _sessions("it", IgnoresRateLimits), initial=LOCAL_PI_NAME,
               compete=True)


def test_rate_limit_ignorer_is_never_selected(competing_with_it):
    result = competing_with_it
    assert set(result.active) == {LOCAL_PI_NAME}
    assert result.count("handover") == 0
    assert result.count("fault") == result.count("restart") == 0   # a clamp is not a fault
    assert len(result.horizons) == 2
    for h in result.horizons:
        s = h.scores["it"]
        assert not s.eligible
        assert "violation" in s.reason
        # every shadow move was clamped (output-bound violations may come on top)
        assert s.violations >= NE
        assert h.winner == LOCAL_PI_NAME
    U = result.shadow_u["it"]
    asked = np.vstack([SCENARIO.model.u_nominal, U[:-1]]) + 300.0
    assert np.all(U < asked - 1.0)                # not one shadow move went through as asked
    _check_applied_inputs(result)


def test_rate_limit_ignorer_shadow_is_clamped(competing_with_it):
    U = competing_with_it.shadow_u["it"]
    du = np.abs(np.diff(np.vstack([SCENARIO.model.u_nominal, U]), axis=0))
    assert np.all(du <= RATE + TOL)
    assert np.all(U <= U_MAX + TOL)
    assert np.allclose(U[-1], U_MAX)               # it ran to the upper bounds and stayed


def test_rate_limit_ignorer_in_control_is_clamped_every_sample():
    result = run(SCENARIO, _sessions("it", IgnoresRateLimits), initial="it", compete=False)
    _check_applied_inputs(result)
    du = np.abs(np.diff(np.vstack([SCENARIO.model.u_nominal, result.u]), axis=0))
    assert np.allclose(du[:5], 100.0)              # exactly the rate limit, not the 300 asked
    clamps = [e for e in result.events if e.kind == "clamp"]
    assert len(clamps) == N
    assert {e.controller for e in clamps} == {"it"}
    assert [e.k for e in clamps] == list(range(N))
    assert result.count("fallback") == 0          # a clamp is not a fault
    assert result.count("fault") == result.count("restart") == 0
    assert set(result.active) == {"it"}
    for h in result.horizons:
        # every real move was clamped (output-bound violations may come on top)
        assert not h.scores["it"].eligible and h.scores["it"].violations >= NE
