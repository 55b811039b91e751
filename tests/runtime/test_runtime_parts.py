"""The cloud's parts on their own (runtime/pool.py, arbiter.py, recorder.py, siteview.py): real
in-process sessions of real controllers, the scenario the case study is cut from."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from cloudapc.indices import IndexAccumulator
from cloudapc.market import Budget, InProcessSession, Session
from cloudapc.protocol import ConstraintsUpdate, Observation, PlantSpec
from cloudapc.records import Acted, Event, OracleRecord, SiteReport
from cloudapc.runtime import scenario_spec
from cloudapc.runtime.arbiter import Arbiter, Scorer, policy_of
from cloudapc.runtime.judging import RealJudge
from cloudapc.runtime.pool import ControllerPool, broadcast, fan_out
from cloudapc.runtime.recorder import EventLog, Recorder
from cloudapc.runtime.siteview import SiteView
from cloudapc.scenarios import Scenario, parse_scenario
from cloudapc.site import LOCAL_PI_NAME, LocalPI
from cloudapc.wire import Tick

SHORT = Path(__file__).parents[1] / "data" / "short.toml"
BUDGET = Budget.simulated(10.0, 10.0)


class _Fragile(LocalPI):
    """The site's PI as a vendor whose ``fail`` says when it raises (a tick or new limits)."""

    starts = 0
    fail_tick: int | None = None
    fail_limits = False
    fail_start_after = 99

    def init(self, spec: PlantSpec) -> None:
        type(self).starts += 1
        if type(self).starts > type(self).fail_start_after:
            raise RuntimeError("will not start again")
        super().init(spec)

    def step(self, obs: Observation):  # type: ignore[no-untyped-def]
        if obs.k == type(self).fail_tick:
            raise RuntimeError(f"crashed at {obs.k}")
        return super().step(obs)

    def observe(self, obs: Observation) -> None:
        if obs.k == type(self).fail_tick:
            raise RuntimeError(f"crashed at {obs.k}")
        super().observe(obs)

    def constraints(self, update: ConstraintsUpdate) -> None:
        if type(self).fail_limits:
            raise RuntimeError("refuses the limits")
        super().constraints(update)


def _scenario() -> Scenario:
    return parse_scenario(SHORT.read_text() + "\n[selector]\noracle = false\n")


def _sessions(sc: Scenario, **fragile: object) -> tuple[list[Session], type[_Fragile]]:
    made = type("Fragile", (_Fragile,), {"starts": 0, **fragile})
    sessions: list[Session] = [InProcessSession(LOCAL_PI_NAME, LocalPI, 2, hosting="site"),
                               InProcessSession("fragile", made, 2)]
    for s in sessions:
        s.start(scenario_spec(sc))
    return sessions, made


def _obs(sc: Scenario, k: int) -> Observation:
    m = sc.model
    y = tuple(m.x_nominal[list(m.output_states)].tolist())
    return Observation(k=k, t=k * m.dt, y=y, r=y, u_prev=tuple(m.u_nominal.tolist()))


def _pool(sc: Scenario, max_restarts: int = 2, **fragile: object
          ) -> tuple[ControllerPool, EventLog, type[_Fragile]]:
    sessions, made = _sessions(sc, **fragile)
    log = EventLog(sc.model.dt)
    return ControllerPool(sessions, scenario_spec(sc), BUDGET, max_restarts, log), log, made


def test_the_pool_needs_the_local_pi() -> None:
    sc = _scenario()
    vendor = InProcessSession("fragile", _Fragile, 2)
    with pytest.raises(ValueError, match="local PI must be among the sessions"):
        ControllerPool([vendor], scenario_spec(sc), BUDGET, 1, EventLog(1.0))


def test_every_tick_is_answered_and_timed_and_a_crash_is_a_verdict() -> None:
    sc = _scenario()
    pool, _, _ = _pool(sc, fail_tick=3)
    for k in range(5):
        obs = _obs(sc, k)
        ticks = {n: Tick(k=k, shadow=None, real=obs, mode="observe") for n in pool.names
                 if pool.live(n)}
        answers = pool.tick(ticks)
        assert set(answers) == set(ticks)
        if k == 3:
            assert answers["fragile"].verdict == "crash"
            assert "crashed at 3" in answers["fragile"].detail
            pool.exclude("fragile")
        else:
            assert all(a.verdict is None for a in answers.values())
    assert not pool.live("fragile") and pool.absent() == {"fragile": "stopped after a fault"}
    assert len(pool.times.ns["fragile"]["tick"]) == 4  # none once it was out
    assert len(pool.times.ns[LOCAL_PI_NAME]["tick"]) == 5


def test_the_local_pi_is_never_stopped_by_the_pool() -> None:
    sc = _scenario()
    pool, _, _ = _pool(sc)
    pool.exclude(LOCAL_PI_NAME)
    assert pool.live(LOCAL_PI_NAME) and pool.absent() == {}


def test_a_restart_is_counted_and_out_of_restarts_the_vendor_is_retired() -> None:
    sc = _scenario()
    pool, log, made = _pool(sc, max_restarts=1)
    pool.exclude("fragile")
    assert pool.restart_excluded(10) == ["fragile"]
    assert pool.live("fragile") and made.starts == 2
    pool.exclude("fragile")
    assert pool.restart_excluded(20) == []
    assert pool.retired == {"fragile"} and not pool.excluded
    assert [(e.k, e.kind, e.controller) for e in log.events] == [
        (10, "restart", "fragile"), (20, "retired", "fragile")]
    assert log.events[1].detail == "1 restarts used"


def test_a_restart_that_fails_retires_only_that_vendor_with_its_reason() -> None:
    sc = _scenario()
    pool, log, _ = _pool(sc, fail_start_after=1)
    pool.exclude("fragile")
    assert pool.restart_excluded(10) == []
    assert pool.retired == {"fragile"} and pool.live(LOCAL_PI_NAME)
    assert log.events[-1].kind == "retired" and "will not start again" in log.events[-1].detail


def test_a_restarted_vendor_hears_the_limits_in_force_and_the_last_horizon_restarts_none(
) -> None:
    sc = _scenario()
    m = sc.model
    pool, log, made = _pool(sc)
    limits = ConstraintsUpdate(u_min=m.u_min.tolist(), u_max=(m.u_max * 0.9).tolist(),
                               du_max=m.du_max.tolist())
    assert pool.constraints(limits) == {}
    assert pool.limits == limits
    pool.exclude("fragile")
    assert pool.restart_excluded(30, restart=False) == [] and not pool.excluded
    assert made.starts == 1 and not log.events  # the run is over: nothing restarted
    made.fail_limits = True
    pool.exclude("fragile")
    assert pool.restart_excluded(40) == []  # it started but refused the limits in force
    assert pool.retired == {"fragile"} and "refuses the limits" in log.events[-1].detail


def test_a_controller_refusing_new_limits_is_named() -> None:
    sc = _scenario()
    m = sc.model
    pool, _, _ = _pool(sc, fail_limits=True)
    faults = pool.constraints(ConstraintsUpdate(u_min=m.u_min.tolist(), u_max=m.u_max.tolist(),
                                                du_max=m.du_max.tolist()))
    assert set(faults) == {"fragile"} and "refuses the limits" in faults["fragile"]


def test_fan_out_submits_every_tick_before_collecting_any() -> None:
    """Each session's answer is computed at submit in process: the order of calls shows it."""
    sc = _scenario()
    calls: list[str] = []

    class Logged(InProcessSession):
        def submit(self, tick: Tick, budget: Budget) -> None:
            calls.append(f"submit {self.name}")
            super().submit(tick, budget)

        def collect(self):  # type: ignore[no-untyped-def]
            calls.append(f"collect {self.name}")
            return super().collect()

    a, b = Logged(LOCAL_PI_NAME, LocalPI, 2), Logged("other", LocalPI, 2)
    for s in (a, b):
        s.start(scenario_spec(sc))
    obs = _obs(sc, 0)
    fan_out({a: Tick(k=0, shadow=None, real=obs, mode="observe"),
             b: Tick(k=0, shadow=None, real=obs, mode="observe")}, BUDGET)
    assert calls == [f"submit {LOCAL_PI_NAME}", "submit other", f"collect {LOCAL_PI_NAME}",
                     "collect other"]


def _arbiter(sc: Scenario, compete: bool = True, initial: str = LOCAL_PI_NAME
             ) -> tuple[Arbiter, EventLog]:
    sessions, _ = _sessions(sc)
    log = EventLog(sc.model.dt)
    recorder = Recorder(log, None, None)
    return Arbiter(sc, [s.name for s in sessions], {s.name: s.info for s in sessions},
                   initial, compete, recorder), log


def _no_oracle(winner: str) -> OracleRecord | None:
    return None


def test_the_arbiter_picks_the_best_score_and_resets_the_horizon() -> None:
    sc = _scenario()
    arb, _ = _arbiter(sc)
    arb.acc[LOCAL_PI_NAME].error, arb.acc["fragile"].error = 5.0, 1.0
    Ne = sc.horizon_samples
    record, decision, used = arb.close_horizon(Ne - 1, [LOCAL_PI_NAME] * Ne, set(), _no_oracle,
                                               None)
    assert decision.winner == "fragile" and decision.handover
    assert record.winner == "fragile" and record.active == LOCAL_PI_NAME and record.index == 0
    assert used == {LOCAL_PI_NAME: None, "fragile": 0.5}
    assert all(a.error == 0.0 for a in arb.acc.values())
    arb.acc[LOCAL_PI_NAME].error, arb.acc["fragile"].error = 5.0, 1.0
    arb.clamps["fragile"] = 2  # the site clamped its real moves: violations, not eligible
    record, decision, _ = arb.close_horizon(2 * Ne - 1, [LOCAL_PI_NAME] * Ne, set(),
                                            _no_oracle, None)
    assert record.scores["fragile"].violations == 2 and not record.scores["fragile"].eligible
    assert decision.winner == LOCAL_PI_NAME and record.index == 1
    assert arb.clamps == {LOCAL_PI_NAME: 0, "fragile": 0}


def test_a_handover_is_held_by_a_site_fault_and_by_the_dwell() -> None:
    sc = parse_scenario(SHORT.read_text() + "\n[site]\nmin_dwell_h = 1.0\n")
    arb, log = _arbiter(sc)
    arb.hand_over(100, "fragile", "rho")
    assert arb.active == LOCAL_PI_NAME
    assert log.events[-1].kind == "handover-held" and "site fault not cleared: rho" in \
        log.events[-1].detail
    arb.hand_over(100, "fragile", None)
    assert arb.active == "fragile" and arb.handing_over and arb.last_switch == 100
    steps = round(0.5 / sc.model.dt)  # half the dwell later
    arb.hand_over(100 + steps, LOCAL_PI_NAME, None)
    assert arb.active == "fragile" and "minimum dwell" in log.events[-1].detail


def test_a_vendor_in_control_far_worse_than_its_shadow_is_flagged_and_unpaid() -> None:
    sc = parse_scenario(SHORT.read_text() + "\n[selector]\noracle = false\n"
                        "real_ratio_hard = 3.0\n")
    arb, log = _arbiter(sc, initial="fragile")
    r = [10.0, 1.0]
    for k in range(5):  # the real plant 2 off the set-point, its shadow and the PI's on it
        arb.judge_sample(k, r, [12.0, 1.0], [10.0, 1.0], [10.01, 1.0])
    assert "fragile" in arb.judge.distrusted and log.events[-1].kind == "underperformed"
    assert arb.why_not([1.0, 2.0]) is not None and "judged on the real plant" in \
        arb.why_not([1.0, 2.0])
    assert arb.payments(["fragile"] * 10) == []  # flagged this horizon: unpaid
    assert arb.payments(["fragile"] * 10)[0].vendor == "fragile"  # the next one is paid


def test_the_judge_flags_at_the_horizon_end_below_the_hard_threshold_and_settles() -> None:
    """Without a hard threshold a vendor far worse than its shadow is flagged only when the
    horizon is closed; settling hands back who was flagged and starts the next horizon
    clean, the distrust staying for the run; the local PI is never judged."""
    sc = parse_scenario(SHORT.read_text() + "\n[selector]\noracle = false\n"
                        "real_ratio = 2.0\n")
    log = EventLog(sc.model.dt)
    judge = RealJudge(sc, log)
    r = [10.0, 1.0]
    for k in range(5):
        judge.sample(k, "fragile", r, [12.0, 1.0], [10.0, 1.0], [10.01, 1.0])
        judge.sample(k, LOCAL_PI_NAME, r, [12.0, 1.0], [10.0, 1.0], [10.01, 1.0])
    assert judge.why_distrusted("fragile") is None and log.events == []
    judged = judge.close(4)
    assert [j.controller for j in judged] == ["fragile"] and judged[0].flagged
    assert log.events[-1].kind == "underperformed" and log.events[-1].k == 5
    assert judge.why_distrusted(LOCAL_PI_NAME) is None
    assert judge.flagged_now == {"fragile"}
    judge.settle()
    assert judge.flagged_now == set()
    assert judge.why_distrusted("fragile") is not None
    assert judge.close(9) == ()  # nothing summed since


def test_broadcast_names_each_refusal_and_follow_site_moves_the_local_pi_copy() -> None:
    sc = _scenario()
    sessions, _ = _sessions(sc, fail_limits=True)
    m = sc.model
    limits = ConstraintsUpdate(u_min=tuple(m.u_min.tolist()), u_max=tuple(m.u_max.tolist()),
                               du_max=tuple(m.du_max.tolist()))
    faults = broadcast(sessions, limits, BUDGET)
    assert list(faults) == ["fragile"] and "refuses the limits" in faults["fragile"]
    pool = ControllerPool(sessions, scenario_spec(sc), BUDGET, 0, EventLog(m.dt))
    held = tuple(float(v) for v in 0.5 * (m.u_min + m.u_max))  # moves not the PI's own
    obs = _obs(sc, 3).model_copy(update={"u_prev": held})
    pool.follow_site(3, obs)  # the site's PI was handed the plant from ``obs``
    site_pi, fresh = (InProcessSession(n, LocalPI, 2, hosting="site") for n in ("site", "new"))
    for s in (site_pi, fresh):
        s.start(scenario_spec(sc))
    site_pi.submit(Tick(k=3, shadow=None, real=obs, mode="handover"), BUDGET)
    site_pi.collect()
    off = obs.model_copy(update={"k": 4, "t": 4 * m.dt, "y": (obs.y[0] + 0.5, obs.y[1])})
    answers = fan_out({s: Tick(k=4, shadow=None, real=off, mode="step")
                       for s in (pool.by_name[LOCAL_PI_NAME], site_pi, fresh)}, BUDGET)
    assert answers[LOCAL_PI_NAME].verdict is None
    assert answers[LOCAL_PI_NAME].u == answers["site"].u  # the copy is the site's PI
    assert answers[LOCAL_PI_NAME].u != answers["new"].u   # not one that never followed


def test_a_vendor_without_a_move_loses_the_plant_and_the_local_pi_never_does() -> None:
    sc = _scenario()
    arb, _ = _arbiter(sc, initial="fragile")
    assert arb.why_not(None) == "after a fault of fragile"
    assert arb.why_not([1.0, 1.0]) is None
    arb.site_took(7, LOCAL_PI_NAME, "site")
    assert arb.active == LOCAL_PI_NAME and arb.site_fallback and arb.last_switch == 7
    assert arb.why_not(None) is None


def test_alone_a_controller_the_site_took_the_plant_from_gets_it_back() -> None:
    sc = _scenario()
    arb, _ = _arbiter(sc, compete=False, initial="fragile")
    arb.site_took(3, LOCAL_PI_NAME, "site")
    Ne = sc.horizon_samples
    _, decision, used = arb.close_horizon(Ne - 1, ["fragile"] * 3 + [LOCAL_PI_NAME] * (Ne - 3),
                                          set(), _no_oracle, None)
    assert decision.winner == "fragile" and decision.handover
    assert set(used) == {LOCAL_PI_NAME}  # alone: only the one in control is scored
    _, decision, _ = arb.close_horizon(2 * Ne - 1, [LOCAL_PI_NAME] * Ne, {"fragile"},
                                       _no_oracle, None)
    assert decision.winner == LOCAL_PI_NAME and not decision.handover  # retired: no way back


def test_the_scorer_holds_a_vendor_to_its_price_and_rating() -> None:
    sc = parse_scenario(SHORT.read_text() + "\n[selector]\noracle = false\nprice_weight = 0.01\n"
                        "min_rating = 0.3\n")
    sessions, _ = _sessions(sc)
    infos = {s.name: s.info for s in sessions}
    ratings = {"fragile": 0.1}
    scorer = Scorer(policy_of(sc), infos, 0.5, lambda n: ratings.get(n))
    acc = IndexAccumulator(sc.W_e, sc.W_u, sc.Psi)
    acc.error = 1.0
    s = scorer("fragile", acc)
    assert s.name == "fragile"
    assert s.price_term == pytest.approx(0.01 * infos["fragile"].price * 0.5)
    assert s.total == pytest.approx(1.0 + s.price_term)
    assert not s.eligible and "rating 0.100 below the site's minimum 0.3" in s.reason
    ratings["fragile"] = 0.9
    assert scorer("fragile", acc).eligible
    assert scorer(LOCAL_PI_NAME, acc).eligible  # the site's own: never held to a rating
    assert scorer("fragile", acc, hours=2.0).price_term == pytest.approx(
        0.01 * infos["fragile"].price * 2.0)
    assert scorer("fragile", acc, distrusted="judged").eligible is False


def test_the_recorder_hands_each_horizon_its_own_events() -> None:
    sc = _scenario()
    sessions, _ = _sessions(sc)
    log = EventLog(sc.model.dt)
    recorder = Recorder(log, None, None)
    arb = Arbiter(sc, [s.name for s in sessions], {s.name: s.info for s in sessions},
                  LOCAL_PI_NAME, True, recorder)
    log.add(3, "fault", "fragile", "crash", "crash")
    Ne = sc.horizon_samples
    record, _, used = arb.close_horizon(Ne - 1, [LOCAL_PI_NAME] * Ne, set(), _no_oracle, None)
    recorder.horizon(record, [], used)
    assert recorder.horizons == [record] and log.recorded == 1
    log.add(Ne + 1, "clamp", "fragile")
    assert [e.k for e in log.unrecorded()] == [Ne + 1] and log.unrecorded() == []
    assert recorder.unwritten == []  # no ledger: nothing is kept to write


def test_the_recorder_writes_each_closed_horizon_once_the_move_is_out(tmp_path: Path) -> None:
    """With a ledger, a closed horizon waits in ``unwritten`` until :meth:`settle`, which
    writes it in one transaction; the ledger then holds it and verifies."""
    from cloudapc.ledger import Ledger, VendorEntry

    sc = _scenario()
    with Ledger(tmp_path / "l.db") as led:
        run = led.begin_run(sc, [VendorEntry(name=LOCAL_PI_NAME, signature_status="site"),
                                 VendorEntry(name="fragile", signature_status="verified")])
        sessions, _ = _sessions(sc)
        log = EventLog(sc.model.dt)
        recorder = Recorder(log, run, None)
        arb = Arbiter(sc, [s.name for s in sessions], {s.name: s.info for s in sessions},
                      LOCAL_PI_NAME, True, recorder)
        log.add(3, "clamp", LOCAL_PI_NAME, "a clamp")
        Ne = sc.horizon_samples
        record, _, used = arb.close_horizon(Ne - 1, [LOCAL_PI_NAME] * Ne, set(), _no_oracle,
                                            None)
        recorder.horizon(record, arb.payments([LOCAL_PI_NAME] * Ne), used)
        assert len(recorder.unwritten) == 1
        assert led.rows("SELECT count(*) AS n FROM horizons")[0]["n"] == 0
        recorder.settle()
        assert recorder.unwritten == []
        assert led.rows("SELECT count(*) AS n FROM horizons")[0]["n"] == 1
        assert [r["kind"] for r in led.rows("SELECT kind FROM events")] == ["clamp"]
        assert led.verify()[0].ok


def test_a_sample_the_site_estimated_is_not_judged_on_the_real_plant() -> None:
    """NaN where the site stood an estimate in: the real index stays a number, and a vendor
    far off the set-point on the samples that were read is still flagged."""
    sc = parse_scenario(SHORT.read_text() + "\n[selector]\noracle = false\n"
                        "real_ratio_hard = 3.0\n")
    arb, _ = _arbiter(sc, initial="fragile")
    r = [10.0, 1.0]
    arb.judge_sample(0, r, [math.nan, 1.0], [10.0, 1.0], [10.01, 1.0])
    for k in range(1, 6):
        arb.judge_sample(k, r, [12.0, 1.0], [10.0, 1.0], [10.01, 1.0])
    sums = arb.judge.real.sums["fragile"]
    assert math.isfinite(sums[0]) and sums[3] == 5
    assert "fragile" in arb.judge.distrusted


def test_the_site_view_counts_only_checked_readings_of_a_real_plant() -> None:
    sc = _scenario()
    view = SiteView(sc, 0)
    names = [s.name for s in sc.model.outputs]
    u = tuple(sc.model.u_nominal.tolist())
    rep = SiteReport(0, (10.0, 1.1), frozenset({names[1]}), u, None, False, None, None, (),
                     None)
    assert view.read(rep, scored=True) is True
    assert view.pause is (not sc.disturbance_measured) and view.fault() == names[1]
    later = SiteReport(1, (10.1, 1.2), frozenset({names[1]}), u, None, False, None, None, (),
                       Acted(0, LOCAL_PI_NAME, None, False, frozenset({names[1]}),
                             (Event(0, 0.0, "clamp", LOCAL_PI_NAME),)))
    view.acted(later)
    assert view.Y[1][0] == 10.1 and math.isnan(view.Y[1][1])  # the estimate is not the plant
    assert view.active == [LOCAL_PI_NAME] and list(view.U[0]) == list(u)
    down = SiteReport(2, (10.1, 1.2), frozenset(), u, None, True, None, None, (), None)
    view.read(down, scored=True)
    assert view.pause and view.fault() == "link to the cloud"
