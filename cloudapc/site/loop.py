"""The site's half of the loop (DESIGN.md, the seed's Fig. 1): what runs at the plant.

Once per sample ``k`` (:meth:`SiteLoop.sample`): read the plant through its gateway and check
every reading (:meth:`SiteLoop.sense`), report it to the cloud over the link and wait for the
cloud's move until the deadline, then move the plant (:meth:`SiteLoop.act`): the cloud's
controller's move, checked and clamped by the safety layer, or, at any fault (a reading the site
does not trust, no move by the deadline, a link that is down, the cloud's word), the local PI's,
within the same sample. The site never applies a move it has not checked, nor one for another
sample (the link refuses those).

The cloud's half (``cloudapc/runtime/cloud.py``) never touches the plant: it learns what the
site did from the next report. Control goes from the local PI to a vendor only at a horizon's
start, where the cloud's selector decides; the site refuses any other switch to a vendor.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Literal, Protocol

from cloudapc.model.spec import plant_spec
from cloudapc.protocol import Observation, PlantSpec
from cloudapc.records import Acted, CloudMove, Event, EventKind, SiteReport
from cloudapc.scenarios import Scenario
from cloudapc.site.control import Control, Failure
from cloudapc.site.gateway import PlantGateway, Truth
from cloudapc.site.local_pi import LOCAL_PI_NAME
from cloudapc.site.monitor import Reading
from cloudapc.site.pace import PACE, PaceWatch
from cloudapc.site.record import SiteRecord
from cloudapc.site.safety import SafetyLayer
from cloudapc.site.sensing import Sensing

log = logging.getLogger("cloudapc.site")


def _finite(truth: Truth | None) -> Truth | None:
    """A simulation's truth, where every value of it is a number."""
    if truth is None or not all(math.isfinite(v) for v in (*truth.x, *truth.y)):
        return None
    return truth


class CloudLink(Protocol):
    """The site's link to the cloud: in process (``cloudapc/link/local.py``) or the real one
    (``cloudapc/link/site.py``)."""

    def down(self, k: int) -> bool:
        """Whether the link is down as the site lives sample ``k`` (it may redial here)."""
        ...

    def exchange(self, report: SiteReport) -> CloudMove | None:
        """Report, and the cloud's checked move for the report's sample; None when none came
        by the deadline, or the link is down."""
        ...


class SiteLoop:
    """One site's run of ``scenario`` on ``plant``, linked to the cloud by ``link``.
    ``initial``: the controller in control at the start (the cloud's choice; a vendor for a
    run of that controller alone). ``spec``: what the local PI is designed from (default the
    scenario's nominal spec; ``compete`` hands it the spec the vendors have). ``u0``: where
    the actuators stand at the start (default the nominal inputs: a simulation's start)."""

    def __init__(self, scenario: Scenario, plant: PlantGateway, link: CloudLink,
                 initial: str = LOCAL_PI_NAME, spec: PlantSpec | None = None,
                 u0: Sequence[float] | None = None) -> None:
        self.scenario = sc = scenario
        self.model = model = sc.model
        self.plant, self.link = plant, link
        self.r = sc.setpoint_samples()
        self.sensing = Sensing(sc)
        self.safety = SafetyLayer(model.u_min.tolist(), model.u_max.tolist(),
                                  model.du_max.tolist())
        self.pace = PaceWatch(plant, sc.horizon_samples, sc.site.late_share)
        self.control = Control(spec if spec is not None else plant_spec(model, sc.W_e, sc.W_u),
                               initial, sc.horizon_samples, self.safety)
        self.u_applied = model.u_nominal.tolist() if u0 is None else list(u0)
        self.link_down = False  # as the site lived the last sample
        self.acted: Acted | None = None  # the last sample's, for the next report
        self.obs: Observation | None = None
        self.record = SiteRecord(model, sc.n_samples)

    @property
    def active(self) -> str:
        """The controller in control."""
        return self.control.active

    def event(self, events: list[Event], k: int, kind: EventKind, controller: str,
              detail: str = "", verdict: str | None = None, active: bool = False) -> None:
        events.append(Event(k, k * self.model.dt, kind, controller, detail, verdict, active))

    def sample(self, k: int) -> None:
        """Sample ``k``: sense, report, move."""
        report = self.sense(k)
        self.act(k, self.link.exchange(report))

    def finish(self) -> SiteReport:
        """After the last sample: the final reading, checked, reported (no move is due)."""
        N = self.scenario.n_samples
        self.link_down = self.link.down(N)
        sensed = self.plant.sense(N)
        seen = self.sensing.last(sensed.y, self.u_applied, sensed.repeat)
        y = seen.y
        truth = _finite(self.plant.truth())
        self.record.outputs(N, seen.y, seen.faulty, None if truth is None else truth.y)
        report = SiteReport(N, tuple(y), self.faulty, tuple(self.u_applied), None,
                            self.link_down, None if truth is None else tuple(truth.x),
                            None if truth is None else tuple(truth.y), (), self.acted)
        self.link.exchange(report)
        return report

    # -- sensing ---------------------------------------------------------------------------
    def sense(self, k: int) -> SiteReport:
        """Read and check the plant at ``k`` (docs/faults.md); the report for the cloud."""
        limits = self.scenario.limits_from(k)
        if limits is not None:  # the site enforces them; the local PI plans within them
            self.safety.set_limits(limits)
            self.control.pi.constraints(limits)
        events: list[Event] = []
        sensed = self.plant.sense(k)
        self.keep_pace(events, k)
        seen = self.sensing.read(k, sensed.y, self.u_applied, sensed.repeat)
        for f in seen.found:
            self.event(events, k, "site-fault", "site", f.text())
        for name in seen.cleared:
            self.event(events, k, "fault-cleared", "site",
                       f"{name}: readings pass every check again")
        was_down, self.link_down = self.link_down, self.link.down(k)
        if self.link_down != was_down:
            self.event(events, k, "site-fault" if self.link_down else "fault-cleared", "site",
                       "link to the cloud lost: the local PI keeps the plant, the site dials "
                       "again" if self.link_down else "link to the cloud back")
        truth = _finite(self.plant.truth())
        if truth is None:  # a real plant: a hard bound is watched on the checked readings
            self.bound_check(events, k, seen.y)
        self.record.outputs(k, seen.y, seen.faulty, None if truth is None else truth.y)
        d = self.disturbance(events, k, sensed.d)
        self.record.events.extend(events)
        self.sensing.track(k, seen, self.u_applied, self.link_down, d)
        self.obs = Observation(k=k, t=k * self.model.dt, y=tuple(seen.y),
                               r=tuple(self.r[k].tolist()), u_prev=tuple(self.u_applied))
        report = SiteReport(k, tuple(seen.y), self.faulty, tuple(self.u_applied),
                            None if d is None else tuple(d), self.link_down,
                            None if truth is None else tuple(truth.x),
                            None if truth is None else tuple(truth.y), tuple(events),
                            self.acted)
        self.acted = None
        return report

    @property
    def faulty(self) -> frozenset[str]:
        """The signals the site holds faulty, and ``pace`` while the pace alarm stands."""
        faulty = self.sensing.faulty
        return faulty | {PACE} if self.pace.alarm else faulty

    def keep_pace(self, events: list[Event], k: int) -> None:
        """Each sample the site began late, an event; the pace alarm raised or cleared."""
        late, turned = self.pace.sample(k)
        for j in late:
            self.event(events, k, "late", "site", f"sample {j} began late: the site is behind "
                       f"the plant's clock")
        if turned is True:
            self.event(events, k, "site-fault", "site", f"pace: {self.pace.text()}: the local "
                       f"PI keeps the plant until the site keeps pace")
        elif turned is False:
            self.event(events, k, "fault-cleared", "site", f"pace: {self.pace.window} samples "
                       f"in a row on time")

    def disturbance(self, events: list[Event], k: int, d: Sequence[float] | None
                    ) -> list[float] | None:
        """The measured disturbance at ``k`` (None where none is measured); a reading that is
        not a number is replaced by the last one known, and said."""
        got, turned = self.sensing.disturbance(d)
        if turned is not None:
            assert d is not None  # only a reading turns
            self.event(events, k, "fault-cleared" if turned else "site-fault", "site",
                       "disturbance: readings are numbers again" if turned else
                       f"disturbance reading {list(d)}: the last known one, "
                       f"{self.sensing.d}, stands in until it reads a number")
        return got

    def bound_check(self, events: list[Event], k: int, y: Sequence[float]) -> None:
        """The plant outside a hard bound under the controller in control: an incident."""
        if self.sensing.outside(y):
            self.event(events, k, "output-bound", self.active, f"y = {list(y)}", active=True)

    # -- moving the plant ------------------------------------------------------------------
    def act(self, k: int, move: CloudMove | None) -> None:
        """The real move over ``k``: the cloud's controller's, else the local PI's after a
        fallback in this sample; clamped by the safety layer and applied to the plant."""
        seen, obs = self.sensing.seen, self.obs
        assert seen is not None and obs is not None  # sensed first
        events: list[Event] = []
        if move is not None and not self.follow(k, move.controller, events):
            move = None
        hold, resumed = self.must_hold(k, events)
        local = None
        if not hold:  # held, the local PI is left as it was: it never follows an estimate
            local = self.local_pi(k, *self.control.tick(obs), None)
        real = local if self.control.local else (move.u if move is not None else None)
        why, fallback = self.fallback_reason(k, seen, move)
        if why is not None:
            real = self.fall_back(k, obs, why, events, step=not hold)
        if hold or real is None:  # held, or the local PI itself failed: the input stays put,
            real = self.u_applied  # the safest move there is
        applied, clamped = self.safety.clamp(real, self.u_applied)
        if clamped:
            self.event(events, k, "clamp", self.active, f"{list(real)} -> {applied}",
                       active=True)
        read = self.plant.act(k, applied)  # where the actuators really went
        act = self.sensing.actuators(applied, read)
        # a position that does not read as a number: the command stands in for it
        moved = [m if math.isfinite(m) else a for m, a in zip(read, applied, strict=True)]
        for f in act.found:
            self.event(events, k, "site-fault", "site", f.text())
        for name in act.cleared:
            self.event(events, k, "fault-cleared", "site", f"{name}: follows its command again")
        self.u_applied = moved
        after = _finite(self.plant.truth())
        if after is not None:
            self.bound_check(events, k + 1, after.y)
        self.record.moved(k, moved, self.active)
        self.record.events.extend(events)
        self.acted = Acted(k, self.active, fallback, clamped, self.faulty, tuple(events),
                           resumed and self.control.local)

    def follow(self, k: int, controller: str, events: list[Event]) -> bool:
        """The cloud's choice of controller: the local PI at once, a vendor only at a
        horizon's start (where the selector decides). False: refused, no move taken."""
        if self.control.follow(k, controller):
            return True
        self.event(events, k, "site-fault", "site",
                   f"the cloud named {controller} in control mid-horizon (sample {k}): "
                   f"refused, {self.active} keeps the plant")
        return False

    def fallback_reason(self, k: int, seen: Reading, move: CloudMove | None
                        ) -> tuple[str | None, Literal["site", "vendor"] | None]:
        """Why the local PI must take the plant from a vendor now, and for whose fault."""
        active = self.active
        if active == LOCAL_PI_NAME:
            return None, None
        if seen.faulty:
            vendors = move is not None and move.u is not None
            return (f"site fault on {', '.join(sorted(seen.faulty))}",
                    "site" if vendors or self.link_down else "vendor")
        if self.pace.alarm:
            return f"pace: {self.pace.text()}", "site"
        if self.link_down:
            return f"link to the cloud lost: no move from {active}", "site"
        if move is None:
            if self.link.down(k):  # it dropped while the site waited for the move
                return f"link to the cloud lost while the site waited for {active}'s move", \
                    "site"
            return f"watchdog: no move from {active} by the deadline", "site"
        if move.fallback is not None:
            return move.fallback, "vendor"
        if move.u is None:
            return f"after a fault of {active}", "vendor"
        unusable = self.safety.valid(move.u)
        if unusable is not None:  # the link checks its values; the site, that they fit
            return f"an unusable move from the cloud for {active}: {unusable}", "vendor"
        return None, None

    def local_pi(self, k: int, u: list[float] | None, failed: Failure | None,
                 events: list[Event] | None) -> list[float] | None:
        """The local PI's move ``u`` at ``k`` (None when it only observes or failed). A failure
        is an event in ``events`` (None: only logged: in its every-sample tick the cloud's copy
        of it fails alike, and records it)."""
        if failed is None:
            return u
        why, verdict = failed
        log.warning("site: the local PI failed at sample %d (%s): %s", k, verdict, why)
        if events is not None:
            self.event(events, k, "fault", LOCAL_PI_NAME, why, verdict,
                       active=self.control.local)
        return None

    def fall_back(self, k: int, obs: Observation, why: str, events: list[Event],
                  step: bool = True) -> list[float] | None:
        """The plant goes to the local PI within this sample, back-initialised from the applied
        input; its move (None if it failed, or with ``step`` False: the move is held, and the
        local PI takes over once the readings are back)."""
        self.event(events, k, "fallback", LOCAL_PI_NAME, why, active=True)
        return self.local_pi(k, *self.control.fall_back(obs, step), events)

    def must_hold(self, k: int, events: list[Event]) -> tuple[bool, bool]:
        """Whether the site holds the last checked move over ``k`` (``hold.py``), said once
        when it starts and once when it ends, and whether it ends now: on the readings' return
        the local PI starts again from them (a handover: bumpless from the real outputs and the
        held move)."""
        hold, said = self.sensing.held()
        if said:
            self.event(events, k, "site-fault", "site", f"{said}: the last checked move is "
                       f"held until the readings are back")
        elif said == "":
            self.event(events, k, "fault-cleared", "site", "readings back and checked: the "
                       "local PI starts again from them")
            self.control.resume()
        return hold, said == ""
