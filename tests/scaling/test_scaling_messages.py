"""Every message through the scaling and back, and what a vendor actually receives."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence

import numpy as np
from cloudapc_vendor_lmpc import LinearMPC

from cloudapc.market import SandboxSettings, find_plugin
from cloudapc.market.scaling import ScaledInProcessSession, ScaledSandboxSession, VendorScaling
from cloudapc.market.session import Budget, InProcessSession, TickResult
from cloudapc.protocol import ConstraintsUpdate, ControllerInfo, Observation, PlantSpec
from cloudapc.runtime import Hosting, close_sessions, open_sessions, run
from cloudapc.site import LOCAL_PI_NAME, LocalPI
from cloudapc.wire import Constraints, Init, Tick

OBS = Observation(k=12, t=0.024, y=(11.3, 1.37), r=(10.0, 1.4), u_prev=(640.0, 170.5))
UPDATE = ConstraintsUpdate(u_min=(350.0, 0.0), u_max=(1200.0, 600.0), du_max=(80.0, 100.0))


def test_observation_round_trip(scaling: VendorScaling) -> None:
    s = scaling.observation(OBS)
    assert (s.k, s.t) == (OBS.k, OBS.t)                       # time is not scaled
    np.testing.assert_allclose(s.y, [(11.3 - 3) / 17, (1.37 - 1) / 0.5], rtol=1e-15)
    np.testing.assert_allclose(s.u_prev, [340 / 900, 170.5 / 750], rtol=1e-15)
    back = scaling.site_observation(s)
    for name in ("y", "r", "u_prev"):
        np.testing.assert_allclose(getattr(back, name), getattr(OBS, name), rtol=1e-15)


def test_tick_round_trip_with_and_without_a_shadow(scaling: VendorScaling) -> None:
    shadow = OBS.model_copy(update={"y": (9.0, 1.45)})
    for tick in (Tick(k=12, shadow=shadow, real=OBS, mode="step"),
                 Tick(k=12, shadow=None, real=OBS, mode="observe")):
        s = scaling.tick(tick)
        assert (s.k, s.mode) == (tick.k, tick.mode)
        assert s.real == scaling.observation(OBS)
        assert (s.shadow is None) == (tick.shadow is None)
        if tick.shadow is not None:
            assert s.shadow == scaling.observation(shadow)
        Tick.model_validate_json(s.model_dump_json())        # still a valid wire message


def test_constraints_round_trip(scaling: VendorScaling) -> None:
    s = scaling.constraints(UPDATE)
    np.testing.assert_allclose(s.u_min, [50 / 900, 0.0], rtol=1e-15)
    np.testing.assert_allclose(s.u_max, [1.0, 0.8], rtol=1e-15)
    np.testing.assert_allclose(s.du_max, [80 / 900, 100 / 750], rtol=1e-15)
    back = scaling.site_constraints(s)
    for name in ("u_min", "u_max", "du_max"):
        np.testing.assert_allclose(getattr(back, name), getattr(UPDATE, name), rtol=1e-15)


def test_moves_round_trip_and_verdicts_pass_untouched(scaling: VendorScaling) -> None:
    u = [712.25, 99.5]
    np.testing.assert_allclose(scaling.move(scaling.vendor_move(u)), u, rtol=1e-15)
    res = scaling.result(TickResult([1 / 3, 0.2], [1.0, 0.0]))
    np.testing.assert_allclose(res.shadow_u, [600.0, 150.0], rtol=1e-15)
    assert res.u == [1200.0, 0.0]                                 # bounds map exactly
    fault = TickResult(None, None, "timeout", "no answer by the deadline")
    assert scaling.result(fault) is fault
    # a huge but finite answer stays finite: the safety layer clamps it as it would have
    assert all(math.isfinite(v) for v in scaling.move([1e308, -1e308]))


class Recorder(LinearMPC):
    """The reference linear MPC, keeping every argument the platform hands it."""

    info = ControllerInfo(name="recorder", version="0", vendor="Tests Ltd", bandwidth=100.0)

    def __init__(self) -> None:
        self.specs: list[PlantSpec] = []
        self.seen: list[Observation] = []
        self.updates: list[ConstraintsUpdate] = []

    def init(self, spec: PlantSpec) -> None:
        self.specs.append(spec)
        super().init(spec)

    def shadow_step(self, obs: Observation) -> Sequence[float]:
        self.seen.append(obs)
        return super().shadow_step(obs)

    def step(self, obs: Observation) -> Sequence[float]:
        self.seen.append(obs)
        return super().step(obs)

    def observe(self, obs: Observation) -> None:
        self.seen.append(obs)
        super().observe(obs)

    def constraints(self, update: ConstraintsUpdate) -> None:
        self.updates.append(update)
        super().constraints(update)


def _numbers(value: object) -> list[float]:
    """Every number in a JSON-like value."""
    if isinstance(value, bool):
        return []
    if isinstance(value, int | float):
        return [float(value)]
    if isinstance(value, dict):
        return [n for v in value.values() for n in _numbers(v)]
    if isinstance(value, list | tuple):
        return [n for v in value for n in _numbers(v)]
    return []


def _tells(physical: PlantSpec, scenario) -> set[float]:  # type: ignore[no-untyped-def]
    """Physical values a scaled message must not hold: every bound, nominal, rate limit,
    parameter, set-point and constraint of the run (0 and 1 are scaled values too)."""
    out = {v for kind in ("states", "inputs", "disturbances")
           for s in getattr(physical, kind) for v in (s.min, s.max, s.nominal)}
    out |= set(physical.rate_limits) | {p.value for p in physical.parameters}
    out |= {v for trace in scenario.setpoints.values() for _, v in trace}
    out |= {v for c in scenario.constraints for part in (c.u_min, c.u_max, c.du_max)
            for v in part.values()}
    return out - {0.0, 1.0}


def test_a_vendor_in_a_run_never_sees_a_physical_value(short, physical, scaling) -> None:
    rec = Recorder()
    sessions = [InProcessSession(LOCAL_PI_NAME, LocalPI, 2, hosting="site"),
                ScaledInProcessSession(scaling, "recorder", rec, 2)]
    for s in sessions:
        s.start(physical)
    scenario = short
    result = run(scenario, sessions, initial=LOCAL_PI_NAME)
    assert result.selected[1:] == ["recorder", "recorder"]     # it drove the plant, too
    assert rec.specs == [scaling.spec] and len(rec.updates) == 1
    # everything it heard, apart from time, within a little of [0, 1]
    values = [v for o in rec.seen for v in (*o.y, *o.r, *o.u_prev)]
    values += [v for u in rec.updates for v in (*u.u_min, *u.u_max, *u.du_max)]
    assert len(values) > 6 * scenario.n_samples
    assert min(values) > -0.05 and max(values) < 1.05
    # and no physical number anywhere, not even in the spec (time and rates aside)
    spec = json.loads(rec.specs[0].model_dump_json(exclude={"nonlinear", "dt", "min_bandwidth"}))
    tells = np.array(sorted(_tells(physical, scenario)))
    for v in _numbers(spec) + values:
        assert not np.any(np.isclose(v, tells, rtol=1e-9, atol=0)), v
    # the physical run applied physical moves
    assert result.u[:, 0].min() > 300 and result.u[:, 0].max() > 500


class Wiretap(ScaledSandboxSession):
    """A scaled sandbox session that keeps every frame it writes to the host."""

    def __init__(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
        super().__init__(*args, **kwargs)
        self.frames: list[object] = []

    def _send(self, message, deadline=None) -> None:  # type: ignore[no-untyped-def]
        self.frames.append(message)
        super()._send(message, deadline)


def test_a_sandboxed_vendor_gets_scaled_frames_and_answers_in_physical_units(
        physical, scaling) -> None:
    s = Wiretap(scaling, find_plugin("lmpc"), 2, SandboxSettings())
    try:
        s.start(physical)
        assert s.hosting == "sandboxed"
        for k in range(3):
            obs = OBS.model_copy(update={"k": k})
            s.submit(Tick(k=k, shadow=obs, real=obs, mode="step" if k else "handover"),
                     Budget.simulated(30.0, 30.0))
            res = s.collect()
            assert res.verdict is None, res.detail
            assert res.u is not None and 540.0 <= res.u[0] <= 740.0   # within 100 of 640
        assert s.constraints(UPDATE, Budget.simulated(30.0, 30.0)) is None
    finally:
        s.close()
    inits = [f for f in s.frames if isinstance(f, Init)]
    assert [f.spec for f in inits] == [scaling.spec]
    ticks = [f for f in s.frames if isinstance(f, Tick)]
    assert len(ticks) == 3 and all(t.real == scaling.observation(OBS.model_copy(
        update={"k": t.k})) for t in ticks)
    assert all(0.0 < v < 1.0 for t in ticks for v in (*t.real.y, *t.real.u_prev))
    (update,) = [f.update for f in s.frames if isinstance(f, Constraints)]
    assert update == scaling.constraints(UPDATE)


def test_the_local_pi_is_never_scaled(physical) -> None:
    hosting = Hosting(in_process=True, scale_for_vendors=True)
    sessions = open_sessions(["inverse"], physical, hosting)
    try:
        by = {s.name: s for s in sessions}
        assert type(by[LOCAL_PI_NAME]) is InProcessSession
        assert by[LOCAL_PI_NAME].hosting == "site"
        assert isinstance(by["inverse"], ScaledInProcessSession)
        assert by["inverse"].controller.arr.u_max.tolist() == [1.0, 1.0]
        assert by[LOCAL_PI_NAME].controller.arr.u_max.tolist() == [1200.0, 750.0]
    finally:
        close_sessions(sessions)
