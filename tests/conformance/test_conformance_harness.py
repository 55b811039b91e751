"""What a plugin sees of a kit run (issue 13): the ticks of a competition. The real plant has an
input-gain mismatch drawn from the run's seed, and every tick carries a shadow observation from
the plugin's own loop on the nominal model, made by the competition's own code, which differs
from the real one as soon as the two loops part; the same seed makes the same plant.

The local PI runs in process, so these need no sandbox (a recording subclass stands in for it).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest

from cloudapc.conformance import Harness, run_kit
from cloudapc.conformance.harness import Target
from cloudapc.conformance.plant import GAIN_ERROR, Mismatch
from cloudapc.indices import IndexAccumulator
from cloudapc.market import InProcessSession
from cloudapc.model import get_plant, output_bounds, rk4_step
from cloudapc.protocol import Observation
from cloudapc.selector import shadow_move, shadow_observation
from cloudapc.site import LOCAL_PI_NAME, LocalPI, SafetyLayer

MODEL = get_plant("surge-tank")


class Seeing(LocalPI):
    """The local PI, keeping every observation it was handed, by verb."""

    made: list[Seeing] = []

    def __init__(self) -> None:
        self.seen: list[tuple[str, Observation]] = []
        Seeing.made.append(self)

    def shadow_step(self, obs: Observation) -> Sequence[float]:
        self.seen.append(("shadow", obs))
        return super().shadow_step(obs)

    def observe(self, obs: Observation) -> None:
        self.seen.append(("observe", obs))
        super().observe(obs)

    def step(self, obs: Observation) -> Sequence[float]:
        self.seen.append(("step", obs))
        return super().step(obs)


@pytest.fixture
def seeing(monkeypatch: pytest.MonkeyPatch) -> Any:
    Seeing.made = []

    def new_session(self: Harness, spec: object = None) -> InProcessSession:
        return InProcessSession(LOCAL_PI_NAME, Seeing, MODEL.n_u, hosting="site")

    monkeypatch.setattr(Harness, "_new_session", new_session)
    return Seeing


def _pairs(c: Seeing) -> list[tuple[Observation, Observation]]:
    """(shadow, real) of every tick: the shadow verb comes first in each."""
    shadows = [o for verb, o in c.seen if verb == "shadow"]
    reals = [o for verb, o in c.seen if verb != "shadow"]
    assert len(shadows) == len(reals)
    return list(zip(shadows, reals, strict=True))


def test_the_mismatch_is_drawn_from_the_seed_within_the_case_study_s_size() -> None:
    a, b = Mismatch.draw(MODEL, 7), Mismatch.draw(MODEL, 7)
    assert a == b, "the same seed, the same plant"
    assert Mismatch.draw(MODEL, 8).gains != a.gains
    for seed in range(50):
        errors = np.abs(np.array(Mismatch.draw(MODEL, seed).gains) - 1.0)
        assert ((errors >= GAIN_ERROR[0]) & (errors <= GAIN_ERROR[1])).all(), seed
    assert Mismatch.none(MODEL).plant(MODEL) is MODEL
    assert a.plant(MODEL).input_gains == a.gains
    with pytest.raises(ValueError, match="non-negative"):
        Mismatch.draw(MODEL, -1)


def test_every_tick_carries_the_competition_s_shadow_which_parts_from_the_real_plant(
        seeing: Any) -> None:
    h = Harness(Target(LOCAL_PI_NAME, None), MODEL, seed=3)
    try:
        s = h.session()
        x0 = (MODEL.x_nominal - [1.0, 0.02]).tolist()
        r = MODEL.x_nominal.tolist()
        tr = h.loop(s, 40, x0=x0, r=lambda k: r, observe_first=5)
    finally:
        h.close()
    (pi,) = seeing.made
    pairs = _pairs(pi)
    assert len(pairs) == 40
    shadow0, real0 = pairs[0]
    assert (shadow0.y, shadow0.u_prev) == (real0.y, real0.u_prev), \
        "both start where the plant does, as a competition's shadow copies do"
    assert all(sh.y != re.y for sh, re in pairs[1:]), "the mismatch parts them at once"
    # the shadow observations are the competition's: its code, on the nominal model, with the
    # shadow moves the controller answered
    safety = SafetyLayer(MODEL.u_min.tolist(), MODEL.u_max.tolist(), MODEL.du_max.tolist())
    acc = IndexAccumulator((1.0, 1.0), (0.0, 0.0))
    x, u = list(x0), MODEL.u_nominal.tolist()
    out = list(MODEL.output_states)
    for i, (sh, _) in enumerate(pairs):
        want = shadow_observation(i, i * MODEL.dt, x, u, tuple(r), out)
        assert sh.model_dump() == want.model_dump(), i
        x, u, _ = shadow_move(MODEL, safety, acc, x, u, tr.shadow[i].tolist(),
                              MODEL.d_nominal.tolist(), r, output_bounds(MODEL))
    # the real observations are the mismatched plant's, under the moves applied
    plant = MODEL.with_input_gains(Mismatch.draw(MODEL, 3).gains)
    x = list(x0)
    for i, (_, re) in enumerate(pairs):
        assert re.y == pytest.approx(tuple(x[j] for j in out), abs=1e-12), i
        x = rk4_step(plant, x, tr.u[i].tolist(), MODEL.d_nominal.tolist(), MODEL.dt)
    assert tr.y[-1] == pytest.approx(x, abs=1e-12)
    assert tr.idle_cpu_s == [], "in process nothing counts the CPU time between ticks"


def test_a_run_reports_its_seed_and_two_fresh_instances_see_the_same_plant(
        seeing: Any) -> None:
    report = run_kit(Target(LOCAL_PI_NAME, None), names=["deterministic"], seed=11)
    assert report.ok and report.seed == 11
    assert report.mismatch == Mismatch.draw(MODEL, 11)
    assert report.as_json()["real_plant"] == {
        "seed": 11, "input_gains": dict(zip(["q_i", "q_w"], report.mismatch.gains,
                                            strict=True))}
    a, b = seeing.made
    assert a.seen == b.seen, "both instances got the same draws and the same ticks"
    assert any(sh.y != re.y for sh, re in _pairs(a))
    fresh = {run_kit(Target(LOCAL_PI_NAME, None), names=["init"]).seed for _ in range(2)}
    assert len(fresh) == 2 and None not in fresh, "without a seed, every run draws its own"
    again = run_kit(Target(LOCAL_PI_NAME, None), names=["deterministic"], seed=11)
    assert Seeing.made[-1].seen == a.seen, "the same seed runs the same experiment again"
    assert again.mismatch == report.mismatch



def test_the_checks_of_mv_limits_alone_run_as_a_controller_alone_does(seeing: Any) -> None:
    """``bounds`` (on the instance ``verbs`` starts for it) and ``unreachable`` get no shadow,
    as a competition's runs of a controller alone do; every other tick carries one."""
    report = run_kit(Target(LOCAL_PI_NAME, None), names=["verbs", "bounds", "unreachable"],
                     seed=5)
    assert report.ok, report.results
    first, alone = seeing.made  # verbs' second instance is carried on into both
    assert [verb for verb, _ in first.seen].count("shadow") == 30  # every tick of its 30
    verbs = [verb for verb, _ in alone.seen]
    assert len(verbs) == 10 + 300 + 750 and "shadow" not in verbs, verbs[:5]
