"""Who controls the plant, and why (DESIGN.md, the seed's 3.3-3.5): the controller in control
judged on the real plant (``judging.py``), every controller scored over each evaluation
horizon, the selection, the handovers and the minimum dwell between switches.

The :class:`Arbiter` is told what happened (a fault against a controller, a sample the one in
control drove, the site's own fallback) and decides at each horizon's end
(:meth:`Arbiter.close_horizon`); the competition loop (``cloud.py``) does what it decided.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

from cloudapc.indices import IndexAccumulator
from cloudapc.ledger import Payment, horizon_payments
from cloudapc.protocol import ControllerInfo
from cloudapc.records import HorizonRecord, OracleRecord
from cloudapc.runtime.judging import RealJudge
from cloudapc.runtime.recorder import Recorder
from cloudapc.scenarios import Scenario
from cloudapc.selector import Decision, Policy, Score, score, select
from cloudapc.site import LOCAL_PI_NAME


def policy_of(scenario: Scenario) -> Policy:
    """The selector's policy as the scenario sets it."""
    sel = scenario.selector
    return Policy(index=sel.index, price_weight=sel.price_weight, max_price=sel.max_price,
                  min_rating=sel.min_rating, currency=sel.currency)


class Scorer:
    """A controller's score from its accumulated index, held to its price and currency as
    admitted (``infos``: a restart cannot reprice) and to its vendor's rating (``rating``:
    None for the site's own controller) over ``hours``."""

    def __init__(self, policy: Policy, infos: Mapping[str, ControllerInfo], hours: float,
                 rating: Callable[[str], float | None]) -> None:
        self.policy, self.infos, self.hours, self.rating = policy, dict(infos), hours, rating

    def __call__(self, name: str, acc: IndexAccumulator, distrusted: str | None = None,
                 hours: float | None = None) -> Score:
        info = self.infos[name]
        return score(name, acc, info.price, self.hours if hours is None else hours,
                     self.policy, self.rating(name), info.currency, distrusted=distrusted)


#: the oracle's replay of the horizon, given the shadows' winner (None: no oracle)
Replay = Callable[[str], OracleRecord | None]


class Arbiter:
    """One run's judging and selection among ``names`` (the local PI among them): ``initial``
    in control at the start; ``compete`` False: only it controls, the local PI standing by."""

    def __init__(self, scenario: Scenario, names: Sequence[str],
                 infos: Mapping[str, ControllerInfo], initial: str, compete: bool,
                 recorder: Recorder) -> None:
        sc = self.scenario = scenario
        self.log = recorder.log
        self.initial, self.compete, self.policy = initial, compete, policy_of(sc)
        self.scorer = Scorer(self.policy, infos, sc.horizon_samples * sc.sample_hours,
                             lambda n: None if n == LOCAL_PI_NAME else recorder.rating(n))
        #: each controller's index over this horizon (its shadow loop's), and its clamps
        self.acc = {n: IndexAccumulator(sc.W_e, sc.W_u, sc.Psi) for n in names}
        self.clamps = dict.fromkeys(names, 0)
        #: the controller in control judged on the real plant
        self.judge = RealJudge(sc, recorder.log)
        self.active = initial
        self.handing_over = True  # the one in control is being handed the plant: its next tick
        self.last_switch: int | None = None  # the last handover or fallback, for the dwell
        self.site_fallback = False  # the last fallback was for a site fault, not the vendor's

    def fault(self, k: int, name: str, verdict: str, detail: str) -> None:
        """``name`` had a verdict at ``k``: counted against its horizon."""
        self.acc[name].faults.append(f"{verdict}: {detail}")
        self.log.add(k, "fault", name, detail, verdict, active=name == self.active)

    def site_took(self, k: int, controller: str, fallback: str | None) -> None:
        """The site's ``controller`` drove sample ``k``; ``fallback``: the site fell back to it
        then (``"site"``: for its own fault; ``"vendor"``: the cloud's)."""
        if fallback is not None:
            self.judge.not_measured()  # its loop took over another's
            self.site_fallback = fallback == "site"
            self.last_switch = k
        self.active = controller

    def resume_under_local_pi(self, k: int) -> None:
        """A run taken up at ``k`` by a cloud that restarted: the site's local PI has the plant
        (as after a fallback for the site's fault), being handed it."""
        self.active, self.site_fallback, self.handing_over = LOCAL_PI_NAME, True, True
        self.last_switch = k

    def judge_sample(self, k: int, r_next: Sequence[float], y_real: Sequence[float],
                     y_shadow: Sequence[float], y_local: Sequence[float]) -> None:
        """Sample ``k`` of the one in control judged on the real plant
        (:meth:`RealJudge.sample`); flagged past the hard threshold, it loses the plant at
        once (:meth:`why_not`)."""
        self.judge.sample(k, self.active, r_next, y_real, y_shadow, y_local)

    def why_not(self, u: Sequence[float] | None) -> str | None:
        """Why the site should take the plant from the vendor in control, whose real move is
        ``u`` (None: it had none, a fault); None: it should not."""
        active = self.active
        if active == LOCAL_PI_NAME:
            return None
        if u is None:
            return f"after a fault of {active}"
        why = self.judge.why_distrusted(active)
        if why is not None:
            return f"{active} judged on the real plant: {why}"
        return None

    def score_of(self, name: str, acc: IndexAccumulator) -> Score:
        return self.scorer(name, acc, self.judge.why_distrusted(name))

    def close_horizon(self, k: int, ran: Sequence[str], retired: set[str], replay: Replay,
                      gains: dict[str, tuple[float, float]] | None
                      ) -> tuple[HorizonRecord, Decision, dict[str, float | None]]:
        """The horizon ending with sample ``k`` (``ran``: who drove each of its samples, ""
        before this cloud's first): every vendor in control judged, every controller scored,
        the next one chosen; its record, the decision and the rating each was held to."""
        h = (k + 1) // self.scenario.horizon_samples - 1
        judged = self.judge.close(k)
        scores, used = self.scores(retired)
        if self.compete:
            decision = select(scores, self.active, LOCAL_PI_NAME, self.policy)
        else:  # alone: a controller the site took the plant from gets it back
            give_back = (self.site_fallback and self.active != self.initial
                         and self.initial not in retired)
            decision = Decision(winner=self.initial if give_back else self.active,
                                handover=give_back)
        drove = [a for a in ran if a]
        hz = self.scenario.horizon_h
        record = HorizonRecord(index=h, start=h * hz, end=(h + 1) * hz,
                               active=max(dict.fromkeys(drove), key=drove.count),
                               scores=scores, winner=decision.winner, judged=judged,
                               oracle=replay(decision.winner), gains=gains)
        for a in self.acc.values():
            a.reset()
        self.clamps = dict.fromkeys(self.clamps, 0)
        return record, decision, used

    def scores(self, retired: set[str]) -> tuple[dict[str, Score], dict[str, float | None]]:
        """Every scored controller's score over the horizon, and the rating each vendor was
        held to (None: the site's own)."""
        scores: dict[str, Score] = {}
        used: dict[str, float | None] = {}
        for name, a in self.acc.items():
            a.violations += self.clamps[name]
            if name in retired and not a.faults:
                a.faults.append("retired: out of restarts")
            if self.compete or name == self.active:
                used[name] = self.scorer.rating(name)
                scores[name] = self.score_of(name, a)
        return scores, used

    def hand_over(self, k: int, winner: str, site_fault: str | None) -> None:
        """The selector's winner takes the plant at ``k``, unless the site has a fault not
        cleared (``site_fault``: which) or the minimum dwell since the last switch has not
        passed."""
        dt, dwell = self.scenario.model.dt, self.scenario.site.min_dwell_h
        held = None
        if site_fault is not None:
            held = f"site fault not cleared: {site_fault}"
        elif self.last_switch is not None and (k - self.last_switch) * dt < dwell - 1e-9 * dt:
            held = (f"minimum dwell: {(k - self.last_switch) * dt:g} of {dwell:g} "
                    f"{self.scenario.model.time_unit} since the last switch")
        if held is not None:
            self.log.add(k, "handover-held", winner, held)
            return
        self.log.add(k, "handover", winner, f"from {self.active}")
        self.active = winner
        self.handing_over = True
        self.last_switch = k

    def payments(self, ran: Sequence[str]) -> list[Payment]:
        """What the horizon's ``ran`` earned its vendors (the local PI and the flagged unpaid);
        the horizon's judging is over."""
        paid = horizon_payments(ran, self.scenario.sample_hours, self.scorer.infos,
                                unpaid={LOCAL_PI_NAME, *self.judge.flagged_now})
        self.judge.settle()
        return paid
