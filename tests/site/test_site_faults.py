"""Faults on site (seed 3.5): each kind injected into a real run is detected, the local PI takes
the plant within a sample, the plant never gets an unsafe input, the shadows stay honest, and the
selected vendor gets the plant back at the first horizon boundary after the fault has cleared."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fault_support import BASE, fault

from cloudapc.link.local import InProcessLink
from cloudapc.market import InProcessSession
from cloudapc.model import get_plant, rk4_step
from cloudapc.runtime import Hosting, RunResult, close_sessions, open_sessions, run, scenario_spec
from cloudapc.runtime.cloud import CloudLoop
from cloudapc.scenarios import Scenario, parse_scenario
from cloudapc.site import LOCAL_PI_NAME, FaultInjector, SiteMonitor, simulated
from cloudapc.site.clock import PlantClock
from cloudapc.site.loop import SiteLoop
from cloudapc.site.monitor import ACTUATOR_SHARE, STUCK_SHARE

DT = 0.002
def scenario(extra: str = "") -> Scenario:
    return parse_scenario(BASE + extra, "faults.toml")


def go(sc: Scenario, names: tuple[str, ...] = ("lmpc", "nmpc")) -> RunResult:
    sessions = open_sessions(names, scenario_spec(sc), Hosting(in_process=True))
    try:
        return run(sc, sessions)
    finally:
        close_sessions(sessions)


@pytest.fixture(scope="module")
def clean() -> RunResult:
    return go(scenario())


def assert_safe(r: RunResult) -> None:
    """Every input the plant got: finite, within its bounds, within its rate limit."""
    m = r.scenario.model
    assert np.all(np.isfinite(r.u))
    assert np.all(r.u >= m.u_min - 1e-9) and np.all(r.u <= m.u_max + 1e-9)
    steps = np.abs(np.diff(np.vstack([m.u_nominal, r.u]), axis=0))
    assert np.all(steps <= m.du_max + 1e-9)


def first(r: RunResult, kind: str) -> int:
    return next(e.k for e in r.events if e.kind == kind)


def appears(kind: str, signal: str | None, clean: RunResult, k0: int) -> int:
    """The first sample a fault from ``k0`` on makes a difference: at once for NaN, a spike or a
    lost link; for a frozen sensor when the process first moves under it, for a stuck actuator
    when its command first leaves where it stuck (the fault-free run tells when)."""
    m = clean.scenario.model
    if kind == "sensor-stuck":
        sig = m.outputs[m.index("outputs", signal or "")]
        series, least = clean.y[:, m.index("outputs", sig.name)], STUCK_SHARE
    elif kind == "actuator-stuck":
        sig = m.inputs[m.index("inputs", signal or "")]
        series, least = clean.u[:, m.index("inputs", sig.name)], ACTUATOR_SHARE
    else:
        return k0
    return next(k for k in range(k0, len(clean.u))
                if abs(series[k] - series[k0 - 1]) > least * (sig.hi - sig.lo))


CASES = [
    ("sensor-nan", "rho"), ("sensor-nan", "v"), ("sensor-spike", "rho"), ("sensor-spike", "v"),
    ("sensor-stuck", "rho"), ("sensor-stuck", "v"), ("link-loss", None),
    ("actuator-stuck", "q_w"), ("actuator-stuck", "q_i"),
]


@pytest.mark.parametrize(("kind", "signal"), CASES,
                         ids=[f"{k}-{s}" if s else k for k, s in CASES])
def test_each_fault_falls_back_within_a_sample_and_returns_after(
        kind: str, signal: str | None, clean: RunResult) -> None:
    sc = scenario(fault(kind, signal))
    r = go(sc)
    k0 = round(0.7 / DT)  # the feed density steps then: the process moves
    assert r.active[k0 - 1] != LOCAL_PI_NAME  # a vendor drove when the fault came
    found = [e for e in r.events if e.kind == "site-fault"]
    assert found and found[0].k == appears(kind, signal, clean, k0), found
    k_fb = first(r, "fallback")
    # the local PI makes the plant's move in the sample the fault is found (an actuator is
    # found when read back after its move: the local PI makes the next one)
    assert k_fb == found[0].k + (1 if kind == "actuator-stuck" else 0)
    assert all(a == LOCAL_PI_NAME for a in r.active[k_fb:500])
    assert_safe(r)
    # cleared within the horizon, back to the selected vendor at its end, and nowhere else
    assert any(e.kind == "fault-cleared" and e.k < 500 for e in r.events)
    assert r.fallback == [(k_fb * DT, 500 * DT)]
    back = next(e for e in r.events if e.kind == "handover" and e.k == 500)
    assert back.controller == r.horizons[1].winner != LOCAL_PI_NAME
    assert r.active[500] == back.controller
    # the faulty reading never went out: the site's estimate stood in while the fault lasted
    # (an open-loop estimate: the level's drifts with the +10 % water gain, 0.1 q_w dt a sample)
    assert np.all(np.isfinite(r.y_site))
    if kind.startswith("sensor"):
        m = sc.model
        j = m.index("outputs", signal or "")
        during = slice(found[0].k, round(0.75 / DT))
        gap = np.abs(r.y_site[during, j] - r.y[during, j])
        if kind == "sensor-spike":  # nearer the truth than the spiked reading
            assert np.all(gap < 0.5 * 0.25 * (m.outputs[j].hi - m.outputs[j].lo))
        if kind == "sensor-stuck":  # the frozen value did not go out
            assert not np.any(r.y_site[during, j] == r.y[k0 - 1, j])
    # measured disturbance: the shadows use no output measurement, so a sensor fault must leave
    # every score as it was in the fault-free run
    if kind != "link-loss":
        for h, h0 in zip(r.horizons, clean.horizons, strict=True):
            assert {n: s.total for n, s in h.scores.items()} == pytest.approx(
                {n: s.total for n, s in h0.scores.items()}, rel=1e-12)


def test_link_loss_pauses_the_evaluation_and_scores_nobody_on_it(clean: RunResult) -> None:
    r = go(scenario(fault("link-loss", None)))
    k0, k1 = 350, round(0.75 / DT)
    for name in ("lmpc", "nmpc", LOCAL_PI_NAME):  # the shadows held while the cloud was cut off
        y = r.shadow_y[name]
        assert np.all(y[k0 + 1:k1 + 1] == y[k0])
        assert not np.all(y[k1 + 1:k1 + 20] == y[k0])
    unscored = [e for e in r.events if e.kind == "unscored"]
    assert len(unscored) == 1 and unscored[0].k == 500 and "25 samples" in unscored[0].detail
    # then each shadow picks up where it stopped: the fault-free one's, 25 samples late (here
    # the whole transient fits in the horizon, so even the index is the same)
    for name in ("lmpc", "nmpc", LOCAL_PI_NAME):
        np.testing.assert_allclose(r.shadow_y[name][k1 + 1:500],
                                   clean.shadow_y[name][k0 + 1:500 - (k1 - k0)], rtol=1e-9)


def test_unsafe_readings_never_reach_the_plant_as_unsafe_inputs() -> None:
    """Every kind at once, overlapping, on both outputs and both inputs, from the first sample."""
    extra = (fault("sensor-nan", "rho", 0.0, 0.1) + fault("sensor-spike", "v", 0.05, 0.3, 1e3)
             + fault("sensor-stuck", "rho", 0.6, 0.9) + fault("link-loss", None, 0.7, 0.75)
             + fault("actuator-stuck", "q_i", 0.65, 0.8) + fault("actuator-stuck", "q_w", 0.8, 1.2)
             + fault("sensor-nan", "v", 1.3, 1.5))
    r = go(scenario(extra))
    assert_safe(r)
    assert np.all(np.isfinite(r.y_site))
    assert r.fallback and r.fallback[-1][1] == pytest.approx(1.5)  # a fault to the end: no return
    assert r.active[-1] == LOCAL_PI_NAME
    assert any(e.kind == "handover-held" for e in r.events)


def test_no_fault_no_alarm_measured_or_estimated() -> None:
    for extra in ("", "disturbance_measured = false\n"):
        r = go(parse_scenario(extra + BASE, "faults.toml"))
        assert r.count("site-fault") == 0 and r.fallback == []


def test_a_sensor_frozen_on_a_process_at_rest_is_harmless_and_not_flagged() -> None:
    """At the nominal point with no mismatch and a steady feed the plant stands still: a frozen
    reading is then the truth, and stays so."""
    sc = parse_scenario('name = "rest"\nduration_h = 1.0\nhorizon_h = 0.5\n'
                        + fault("sensor-stuck", "rho", 0.6, 0.8), "rest.toml")
    r = go(sc)
    assert r.count("site-fault") == 0 and r.fallback == []
    assert np.array_equal(r.y_site, r.y)


def test_faults_with_the_disturbance_estimated_pause_the_scoring() -> None:
    """With an estimated disturbance a faulty reading would reach the shadows through the
    observer: the observer only predicts and those samples are scored for nobody."""
    sc = parse_scenario("disturbance_measured = false\n" + BASE + fault("sensor-nan", "rho"),
                        "estimated.toml")
    r = go(sc)
    k_fb = first(r, "fallback")
    assert k_fb == 350
    assert_safe(r)
    cleared = next(e.k for e in r.events if e.kind == "fault-cleared")
    held = r.d_shadow[k_fb:cleared, 0]
    assert np.all(held == held[0])  # not corrected while the density reads NaN
    unscored = next(e for e in r.events if e.kind == "unscored")
    assert unscored.k == 500 and f"{cleared - k_fb} samples" in unscored.detail
    assert r.active[500] != LOCAL_PI_NAME


def test_the_dwell_time_holds_a_handover_back() -> None:
    free = go(scenario())
    held = go(parse_scenario(BASE + "[site]\nmin_dwell_h = 1.0\n", "dwell.toml"))
    switches = [e.k for e in free.events if e.kind == "handover"]
    assert switches[:2] == [250, 500]  # this trace hands over at 0.5 and again at 1.0
    got = [e.k for e in held.events if e.kind == "handover"]
    assert got == [250]  # 1.0 h is only 0.5 h after the first handover
    why = next(e for e in held.events if e.kind == "handover-held")
    assert why.k == 500 and "minimum dwell" in why.detail


# -- the parts alone -------------------------------------------------------------------------


def test_the_monitor_names_each_check() -> None:
    m = get_plant("surge-tank")
    u, d = m.u_nominal.tolist(), m.d_nominal.tolist()
    mon = SiteMonitor(m, tolerance=0.05, clear_samples=2)
    y0 = m.x_nominal.tolist()
    assert mon.first(y0).found == []
    assert [f.check for f in mon.sensors([math.nan, 1.4], u, d).found] == ["non-finite"]
    # back from NaN: the first reading tells nothing; the next, agreeing with it, clears it
    # (not clear_samples of them: the estimate that stood in may have drifted far)
    assert mon.sensors([10.0, 1.4], u, d).faulty == {"v"}
    assert mon.estimated == [2, 0]
    assert mon.sensors([10.0, 1.4], u, d).cleared == ["v"]
    assert mon.estimated == [0, 0]
    assert [f.check for f in mon.sensors([30.0, 1.4], u, d).found] == ["range"]
    mon = SiteMonitor(m, tolerance=0.05, clear_samples=2)
    mon.first(y0)
    assert [f.check for f in mon.sensors([10.0, 1.45], u, d).found] == ["jump"]
    at_rest = SiteMonitor(m, 0.05, 2)
    at_rest.first(y0)
    for _ in range(3):  # a process at rest reads the same, bit for bit: no fault
        assert at_rest.sensors(y0, u, d).found == []
    # the feed density rose: the model says rho moves, the reading does not
    assert [f.check for f in at_rest.sensors(y0, u, [1.6]).found] == ["stuck"]


def test_a_plant_sample_read_twice_is_not_a_stuck_sensor() -> None:
    """A site that fell behind its plant in real time reads one of the plant's samples twice
    (``Sensed.repeat``): the second reading equals the first bit for bit while the model says
    the process moves. That is the site's lateness, not a stuck sensor; the same reading not
    marked a repeat is one. And the real-time gateway's clock says which readings repeat."""
    m = get_plant("surge-tank")
    u, y0 = m.u_nominal.tolist(), m.x_nominal.tolist()
    d = m.d_nominal.tolist()
    for repeat, found in ((True, []), (False, ["stuck"])):
        mon = SiteMonitor(m, 0.05, 2)
        mon.first(y0)
        for _ in range(3):  # at rest
            assert mon.sensors(y0, u, d).found == []
        # the feed density rose: the model says rho moves, the reading is the last one again
        assert [f.check for f in mon.sensors(y0, u, [1.6], repeat=repeat).found] == found
    # a sensor that freezes right after a repeat is still found at once: the stuck check's
    # history keeps the plant's distinct samples, not the repeat
    fill = m.u_nominal.copy()
    fill[0] *= 1.2  # more feed: the level rises every sample
    x, mon = m.x_nominal.tolist(), SiteMonitor(m, 0.05, 2)
    out = list(m.output_states)
    mon.first([x[i] for i in out])
    for _ in range(3):
        x = rk4_step(m, x, fill.tolist(), d, m.dt)
        assert mon.sensors([x[i] for i in out], fill.tolist(), d).found == []
    frozen = [x[i] for i in out]
    assert mon.sensors(frozen, fill.tolist(), d, repeat=True).found == []
    assert "v" in [f.signal for f in mon.sensors(frozen, fill.tolist(), d).found]
    clock = PlantClock("realtime", 0.1)
    seen = []
    for plant_k in (0, 1, 3, 3, 4):  # the plant's counter at each of the site's readings
        clock.k = plant_k
        seen.append(clock.sensing())
    assert seen == [False, False, False, True, False]


def test_the_injector_holds_stuck_values_and_cuts_the_link() -> None:
    m = get_plant("surge-tank")
    sc = scenario(fault("sensor-stuck", "rho", 0.002, 0.006) + fault("link-loss", None, 0.0, 0.002)
                  + fault("actuator-stuck", "q_w", 0.002, 0.004, 200.0))
    inj = FaultInjector(m, sc.faults)
    assert inj.read(0, [10.0, 1.41]) == [10.0, 1.41]
    assert inj.read(1, [10.0, 1.42]) == [10.0, 1.41]  # held at the last reading
    assert inj.read(2, [10.0, 1.43]) == [10.0, 1.41]
    assert inj.read(3, [10.0, 1.44]) == [10.0, 1.44]
    assert inj.link_down(0) and not inj.link_down(1)
    assert inj.actuate(1, [600.0, 100.0], [600.0, 150.0]) == [600.0, 200.0]
    assert inj.actuate(2, [600.0, 100.0], [600.0, 150.0]) == [600.0, 100.0]


@pytest.mark.parametrize(("extra", "message"), [
    (fault("sensor-nan", "q_w"), "has no output 'q_w'"),
    (fault("actuator-stuck", "rho"), "has no input 'rho'"),
    (fault("link-loss", None).replace('kind = "link-loss"', 'kind = "link-loss"\nsignal = "v"'),
     "names no signal"),
    (fault("sensor-spike", None), "needs signal"),
    (fault("sensor-nan", "v", 0.8, 0.8), "must be after start_h"),
    (fault("sensor-nan", "v", 2.0, 2.5), "starts after the run ends"),
    (fault("sensor-nan", "v", value=1.0), "takes no value"),
    (fault("actuator-stuck", "q_w", value=9e9), "outside q_w's bounds"),
    (fault("sensor-flaky", "v"), "faults.0.kind"),
])
def test_bad_faults_are_refused_in_one_line(extra: str, message: str) -> None:
    with pytest.raises(ValueError, match=message) as info:
        scenario(extra)
    assert "\n" not in str(info.value) and str(info.value).startswith("faults.toml: ")


def test_a_controller_alone_gets_the_plant_back_after_a_site_fault() -> None:
    sc = scenario(fault("sensor-nan", "rho"))
    sessions = open_sessions(["lmpc"], scenario_spec(sc), Hosting(in_process=True))
    try:
        r = run(sc, sessions, initial="lmpc", compete=False)
    finally:
        close_sessions(sessions)
    assert r.fallback == [pytest.approx((0.7, 1.0))]
    assert r.active[349] == "lmpc" and r.active[350] == LOCAL_PI_NAME
    assert r.active[500:] == ["lmpc"] * 250
    assert_safe(r)


def test_after_a_short_outage_the_hold_ends_only_on_trusted_readings() -> None:
    """Both outputs unreadable for 3 samples (under ``site.estimate_samples``): the site holds
    the move while it cannot read, and lets go only in the sample its checks trust both
    readings again, never on the estimate that stood in the first sample they are back."""
    r = go(scenario(fault("sensor-nan", "v", 0.7, 0.706) + fault("sensor-nan", "rho", 0.7,
                                                                  0.706)))
    assert_safe(r)
    held = [e.k for e in r.events if e.kind == "site-fault" and "cannot be read" in e.detail]
    back = [e.k for e in r.events if e.kind == "fault-cleared"
            and e.detail.startswith("readings back and checked")]
    trusted = {e.detail.split(":")[0]: e.k for e in r.events if e.kind == "fault-cleared"
               and "readings pass every check again" in e.detail}
    assert len(held) == 1 and len(back) == 1, [e for e in r.events if e.k >= 340]
    assert set(trusted) == {"v", "rho"}
    assert back[0] >= max(trusted.values()) > held[0] + 2  # let go on trusted readings only
    u = r.u[held[0]:back[0]]
    assert np.all(u == u[0])  # the last checked move, held throughout


def test_after_a_hold_the_clouds_copy_of_the_local_pi_starts_again_as_the_sites_did() -> None:
    """While the site holds its move its local PI does not run; on the readings' return it
    starts again from them. The cloud's copy of it (which its shadow and the oracle's copy are
    taken from) is handed the plant in the same sample the same way: the two laws' states are
    equal from then on while the local PI drives (without it they differ)."""
    sc = scenario(fault("sensor-nan", "v", 0.7, 0.706) + fault("sensor-nan", "rho", 0.7, 0.706))
    sessions = open_sessions(("lmpc",), scenario_spec(sc), Hosting(in_process=True))
    try:
        cloud = CloudLoop(sc, sessions, LOCAL_PI_NAME, True, None, None)
        plant = simulated(sc.model, sc.true_plant, sc.disturbance_samples(),
                          sc.disturbance_measured, sc.faults)
        site = SiteLoop(sc, plant, InProcessLink(cloud, sc.model, sc.faults), LOCAL_PI_NAME,
                        cloud.pool.spec)
        copy = cloud.pool.by_name[LOCAL_PI_NAME]
        assert isinstance(copy, InProcessSession)
        resumed = None
        for k in range(sc.n_samples):
            site.sample(k)  # the cloud takes in what the site did over k - 1, then ticks k
            if resumed is not None:
                break
            if site.acted is not None and site.acted.resumed:
                resumed = k
        assert resumed is not None and site.active == LOCAL_PI_NAME
        real = copy.controller._laws["real"]  # type: ignore[attr-defined]
        np.testing.assert_array_equal(real.x, site.control.pi._laws["real"].x)
    finally:
        close_sessions(sessions)
