"""Hostile controllers in the competition loop (cloudapc.runtime.run).

Any fault of the active controller hands the plant to the local PI within the same sample; the
safety layer clamps every real move; a controller ignoring the rate limits is never selected.
"""

from __future__ import annotations

import numpy as np
import pytest

from cloudapc.market import Session
from cloudapc.protocol import Controller, ControllerInfo
from cloudapc.runtime import run, scenario_spec
from cloudapc.scenarios import parse_scenario
from cloudapc.site import LOCAL_PI_NAME, LocalPI

SCENARIO = parse_scenario("""
name = "hostile-vendors"
plant = "surge-tank"
duration_h = 1.0
horizon_h = 0.5

[mismatch]
q_w = 1.1

[disturbances]
rho_i = [[0.0, 1.5], [0.05, 1.6]]
""", "test_market_runtime_faults")
SPEC = scenario_spec(SCENARIO)
N = SCENARIO.n_samples                     # 500
NE = SCENARIO.horizon_samples              # 250
U_MIN = np.array([300.0, 0.0])
U_MAX = np.array([1200.0, 750.0])
RATE = np.array([100.0, 100.0])
TOL = 1e-9 * 900                           # the safety layer's own relative tolerance
FAULT_K = 60                               # the hostile controllers misbehave from here


def _info(name: str) -> ControllerInfo:
    return ControllerInfo(name=name, version="0.0.1", vendor="Hostile Ltd", price=1.0)


class Hostile(Controller):
    """Holds the applied input (a valid, if lazy, move) until ``FAULT_K``, then ``bad(obs)``."""

    info = _info("bad")

    def init(self, spec):
        self.spec = spec

    def bad(self, obs):
        raise NotImplementedError

    def shadow_step(self, obs):
        return list(obs.u_prev) if obs.k < FAULT_K else self.bad(obs)

    def step(self, obs):
        return list(obs.u_prev) if obs.k < FAULT_K else self.bad(obs)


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


def _sessions(name: str, controller: Controller) -> list[Session]:
    out = [Session(LOCAL_PI_NAME, LocalPI(), 2), Session(name, controller, 2)]
    for s in out:
        s.init(SPEC)
    return out


def _check_applied_inputs(result) -> None:
    U = result.u
    assert U.shape == (N, 2)
    assert np.all(np.isfinite(U)) and np.all(np.isfinite(result.y))
    assert np.all(U >= U_MIN - TOL) and np.all(U <= U_MAX + TOL)
    du = np.abs(np.diff(np.vstack([SCENARIO.model.u_nominal, U]), axis=0))
    assert np.all(du <= RATE + TOL), du.max(axis=0)


HOSTILE = {
    "raises-in-step": (RaisesInStep, FAULT_K, "RuntimeError"),
    "returns-nan": (ReturnsNaN, FAULT_K, "non-finite"),
    "wrong-length": (WrongLength, FAULT_K, "1 values"),
    "returns-string": (ReturnsString, FAULT_K, "step returned"),
    "raises-in-handover": (RaisesInHandover, 0, "handover raised"),
}


@pytest.fixture(scope="module", params=list(HOSTILE), ids=list(HOSTILE))
def fallback_run(request):
    cls, k_fault, reason = HOSTILE[request.param]
    result = run(SCENARIO, _sessions("bad", cls()), initial="bad", compete=False)
    return result, k_fault, reason


def test_the_plant_goes_to_the_local_pi_in_the_sample_of_the_fault(fallback_run):
    result, k_fault, reason = fallback_run
    faults = [e for e in result.events if e.kind == "fault" and e.controller == "bad"]
    assert faults, "the hostile controller's fault was not recorded"
    assert faults[0].k == k_fault
    assert reason in faults[0].detail
    assert result.active[:k_fault] == ["bad"] * k_fault
    assert result.active[k_fault] == LOCAL_PI_NAME
    assert result.active[k_fault:] == [LOCAL_PI_NAME] * (N - k_fault)
    fallbacks = [e for e in result.events if e.kind == "fallback"]
    assert [(e.k, e.controller) for e in fallbacks] == [(k_fault, LOCAL_PI_NAME)]


def test_applied_input_stays_finite_bounded_and_rate_limited(fallback_run):
    result, _, _ = fallback_run
    _check_applied_inputs(result)
    assert result.count("clamp") == 0


def test_fallback_is_bumpless(fallback_run):
    """The local PI is back-initialised from the applied input: its first move is u(k-1)."""
    result, k_fault, _ = fallback_run
    before = SCENARIO.model.u_nominal if k_fault == 0 else result.u[k_fault - 1]
    assert np.abs(result.u[k_fault] - before).max() < 1e-6


def test_the_local_pi_brings_the_plant_back(fallback_run):
    result, _, _ = fallback_run
    e = np.abs(result.y[-1] - result.r[-1])
    assert e[0] < 0.05 and e[1] < 1e-3, e


def test_fallback_in_competition_and_the_faulty_vendor_is_not_reselected():
    result = run(SCENARIO, _sessions("bad", RaisesInStep()), initial="bad", compete=True)
    assert result.active[FAULT_K] == LOCAL_PI_NAME
    assert set(result.active[FAULT_K:]) == {LOCAL_PI_NAME}
    for h in result.horizons:
        assert not h.scores["bad"].eligible
        assert "fault" in h.scores["bad"].reason
        assert h.winner == LOCAL_PI_NAME
    _check_applied_inputs(result)


def test_unconvertible_move_falls_back_instead_of_crashing_the_run():
    result = run(SCENARIO, _sessions("bad", ReturnsUnconvertible()), initial="bad",
                 compete=False)
    assert result.active[FAULT_K] == LOCAL_PI_NAME


# -- a controller that ignores the rate limits -------------------------------------------------
@pytest.fixture(scope="module")
def competing_with_it():
    return run(SCENARIO, _sessions("it", IgnoresRateLimits()), initial=LOCAL_PI_NAME,
               compete=True)


def test_rate_limit_ignorer_is_never_selected(competing_with_it):
    result = competing_with_it
    assert set(result.active) == {LOCAL_PI_NAME}
    assert result.count("handover") == 0
    assert len(result.horizons) == 2
    for h in result.horizons:
        s = h.scores["it"]
        assert not s.eligible
        assert "violation" in s.reason
        assert s.violations == NE                 # every shadow move was clamped
        assert h.winner == LOCAL_PI_NAME
    _check_applied_inputs(result)


def test_rate_limit_ignorer_shadow_is_clamped(competing_with_it):
    U = competing_with_it.shadow_u["it"]
    du = np.abs(np.diff(np.vstack([SCENARIO.model.u_nominal, U]), axis=0))
    assert np.all(du <= RATE + TOL)
    assert np.all(U <= U_MAX + TOL)
    assert np.allclose(U[-1], U_MAX)               # it ran to the upper bounds and stayed


def test_rate_limit_ignorer_in_control_is_clamped_every_sample():
    result = run(SCENARIO, _sessions("it", IgnoresRateLimits()), initial="it", compete=False)
    _check_applied_inputs(result)
    du = np.abs(np.diff(np.vstack([SCENARIO.model.u_nominal, result.u]), axis=0))
    assert np.allclose(du[:5], 100.0)              # exactly the rate limit, not the 300 asked
    clamps = [e for e in result.events if e.kind == "clamp"]
    assert len(clamps) == N
    assert {e.controller for e in clamps} == {"it"}
    assert [e.k for e in clamps] == list(range(N))
    assert result.count("fallback") == 0          # a clamp is not a fault
    assert set(result.active) == {"it"}
    for h in result.horizons:
        assert not h.scores["it"].eligible and h.scores["it"].violations == NE
