"""How a kit run shares its instances (issue 12): a check that needs a fresh instance gets one
that has seen nothing but ``init``; any other may carry on with the one the previous passed
check left, its sample index carrying on; an instance of a failed check, one with a verdict, or
one left with limits other than the spec's is never carried on. The checks' declared starts are
what a passing run needs, and admission runs every hard check, latency too, side by side.

The local PI runs in process, so these need no sandbox (a recording subclass stands in for it).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest

from cloudapc.conformance import CHECKS, Harness, Report, Result, run_kit
from cloudapc.conformance import admission as admission_module
from cloudapc.conformance.harness import Target
from cloudapc.market import InProcessSession
from cloudapc.market.discovery import PluginEntry
from cloudapc.model import get_plant
from cloudapc.protocol import ConstraintsUpdate, Observation
from cloudapc.site import LOCAL_PI_NAME, LocalPI

MODEL = get_plant("surge-tank")


class Recording(LocalPI):
    """The local PI, keeping the sample index of every move it was asked for."""

    made: list[Recording] = []

    def __init__(self) -> None:
        self.ks: list[int] = []
        Recording.made.append(self)

    def step(self, obs: Observation) -> Sequence[float]:
        self.ks.append(obs.k)
        if obs.k == self.bad_k:  # answers three values for two inputs: a verdict
            return [*super().step(obs), 0.0]
        return super().step(obs)

    bad_k = -1


@pytest.fixture
def harness(monkeypatch: pytest.MonkeyPatch) -> Any:
    Recording.made = []
    Recording.bad_k = -1

    def new_session(self: Harness, spec: object = None) -> InProcessSession:
        return InProcessSession(LOCAL_PI_NAME, Recording, MODEL.n_u, hosting="site")

    monkeypatch.setattr(Harness, "_new_session", new_session)
    h = Harness(Target(LOCAL_PI_NAME, None), MODEL)
    yield h
    h.close()


def _controller(session: Any) -> Recording:
    return session.controller  # type: ignore[no-any-return]


def test_fresh_is_untouched_and_a_carried_on_instance_keeps_counting(harness: Harness) -> None:
    first = harness.session()  # as metadata and init: started, no tick yet
    harness.end_check(passed=True)
    assert harness.session(fresh=True) is first, "an untouched instance is still fresh"
    harness.loop(first, 5)
    harness.end_check(passed=True)
    again = harness.session()
    assert again is first, "a check that needs no fresh instance carries on"
    harness.loop(again, 3)
    assert _controller(first).ks == list(range(8)), "its sample index carries on"
    harness.end_check(passed=True)
    fresh = harness.session(fresh=True)
    assert fresh is not first, "a touched instance is not fresh"
    harness.loop(fresh, 2)
    assert _controller(fresh).ks == [0, 1]
    harness.end_check(passed=True)
    assert harness.starts == 2


def test_what_is_never_carried_on(harness: Harness) -> None:
    s = harness.session()
    harness.loop(s, 3)
    harness.end_check(passed=False)  # a failed check's instances are closed
    t = harness.session()
    assert t is not s
    # limits other than the spec's at the end of an experiment
    plant = harness.plant
    tight = ConstraintsUpdate(u_min=tuple(plant.u_min + 1.0), u_max=tuple(plant.u_max),
                              du_max=tuple(plant.du_max))
    harness.loop(t, 4, constraints_at={2: tight})
    harness.end_check(passed=True)
    u = harness.session()
    assert u is not t
    # the spec's own limits sent again (as the verbs check does) do not spoil it
    same = ConstraintsUpdate(u_min=tuple(plant.u_min), u_max=tuple(plant.u_max),
                             du_max=tuple(plant.du_max))
    harness.loop(u, 4, constraints_at={2: same})
    harness.end_check(passed=True)
    assert harness.session() is u
    # a verdict
    Recording.bad_k = _controller(u).ks[-1] + 2
    tr = harness.loop(u, 4)
    assert [v[:2] for v in tr.verdicts] == [(1, "shape")], "verdicts count the experiment's samples"
    assert len(tr.u) == 1 and np.isfinite(tr.u).all()
    harness.end_check(passed=True)
    assert harness.session() is not u
    harness.end_check(passed=True)
    assert harness.starts == 4


def test_the_declared_starts_are_what_a_passing_run_needs() -> None:
    """The local PI starts every instance on demand (in process, nothing ahead), so its starts
    count what the checks need; a plugin's run starts exactly the declared ones ahead (the
    reference tests hold its count to the same sum)."""
    report = run_kit(Target(LOCAL_PI_NAME, None))
    assert report.ok
    assert report.starts == sum(c.starts(MODEL) for c in CHECKS) == 9
    hard = run_kit(Target(LOCAL_PI_NAME, None), kind="hard")
    assert hard.starts == sum(c.starts(MODEL) for c in CHECKS if c.kind == "hard")


def test_admission_runs_every_hard_check_side_by_side(monkeypatch: pytest.MonkeyPatch) -> None:
    """One kit run per vendor with every hard check, latency included, all at once: a tick's
    budget is CPU time, which the others' load does not change."""
    calls: list[tuple[str, Any, Any]] = []
    running, most = [0], [0]
    lock = threading.Lock()

    def fake_run_kit(target: Target, plant: str, **kw: Any) -> Report:
        with lock:
            calls.append((target.name, kw.get("names"), kw.get("kind")))
            running[0] += 1
            most[0] = max(most[0], running[0])
        time.sleep(0.2)
        with lock:
            running[0] -= 1
        results = [Result(c.name, c.kind, "passed", "ok", 0.1) for c in CHECKS
                   if c.kind == "hard"]
        return Report(target.name, plant, results)

    monkeypatch.setattr(admission_module, "run_kit", fake_run_kit)
    plugins = {n: PluginEntry(n, f"{n}:x", f"dist-{n}", "1", None)  # type: ignore[arg-type]
               for n in ("a", "b", "c")}
    outcomes = admission_module.admit(plugins, {}, "surge-tank", None, None)
    assert all(o.passed for o in outcomes.values())
    assert sorted(calls) == [(n, None, "hard") for n in ("a", "b", "c")]
    assert most[0] == 3, "the vendors are checked side by side"
