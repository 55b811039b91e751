"""A competition: admission (signatures, the conformance kit, the stability guard), the
platform run and each controller alone side by side, and the ledger."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

from cloudapc.conformance.guard import Stability, not_checked
from cloudapc.ledger import (
    NEUTRAL,
    CalibratedGains,
    Ledger,
    RatingBook,
    RunRecorder,
    VendorEntry,
)
from cloudapc.market import PluginEntry, Session
from cloudapc.market.isolation import Isolation, isolation
from cloudapc.market.signing import Verdict
from cloudapc.protocol import PlantSpec
from cloudapc.runtime.admission import admit_controllers, hosting_for
from cloudapc.runtime.loop import run
from cloudapc.runtime.records import RunResult
from cloudapc.runtime.sessions import (
    Hosting,
    close_sessions,
    open_session_groups,
    scenario_spec,
)
from cloudapc.scenarios import Scenario
from cloudapc.site import LOCAL_PI_NAME, PlantGateway

#: a calibrated gain is shared with vendors only once its standard deviation is below this
SHARE_STD = 0.01


@dataclass(frozen=True)
class VendorModel:
    """The model the vendors were handed (``[selector] vendor_model``, docs/calibration.md):
    ``source`` the ledger's record its gains are from (None: the nominal model), ``gains`` the
    ones shared (the converged ones), ``why`` what was not given and why."""

    asked: str
    source: CalibratedGains | None = None
    gains: dict[str, float] | None = None
    why: str = ""

    def as_json(self) -> dict[str, object]:
        given = "nominal" if self.gains is None else "calibrated"
        return {"asked": self.asked, "given": given,
                **({} if self.source is None else self.source.as_json()),
                **({} if self.gains is None else {"shared": self.gains}),
                **({"why": self.why} if self.why else {})}

    def line(self) -> str | None:
        """One line for the operator, when the site asked for the calibrated model."""
        if self.asked == "nominal":
            return None
        if self.source is None or self.gains is None:
            return f"vendors were given the nominal model: {self.why}"
        gains = ", ".join(f"{n} {g:.4f}" for n, g in self.gains.items())
        return (f"vendors were given the calibrated model ({gains}; from run "
                f"{self.source.run_id}, horizon {self.source.horizon})"
                + (f"; {self.why}" if self.why else ""))


def vendor_model(scenario: Scenario, ledger: Ledger | None) -> tuple[VendorModel, PlantSpec]:
    """What the site shares with its vendors, and the spec that is: the nominal model, or with
    ``vendor_model = "calibrated"`` the gains the ledger's latest finished calibrated run of
    this scenario ended with, those known to within ``SHARE_STD`` (none yet: the nominal
    model, and this run's calibration is the next one's)."""
    vm = _shared(scenario, ledger)
    if vm.gains is not None:
        try:
            return vm, scenario_spec(scenario, vm.gains)
        except ValueError as exc:  # gains this model cannot take (the plant was changed since)
            assert vm.source is not None
            vm = VendorModel(vm.asked, vm.source, None,
                             f"run {vm.source.run_id}'s gains do not fit: {exc}")
    return vm, scenario_spec(scenario)


def _shared(scenario: Scenario, ledger: Ledger | None) -> VendorModel:
    """The gains :func:`vendor_model` would share, before any spec is made of them."""
    asked = scenario.selector.vendor_model
    if asked == "nominal":
        return VendorModel(asked)
    if ledger is None:
        return VendorModel(asked, why="no ledger to take the calibrated gains from")
    got = ledger.calibrated_gains(scenario.name, scenario.plant)
    if got is None:
        return VendorModel(asked, why=f"the ledger holds no finished calibrated run of "
                                      f"{scenario.name} yet (this run's gains are for the "
                                      f"next)")
    gains = {n: g for n, g in got.gains.items() if got.std.get(n, 1.0) < SHARE_STD}
    loose = sorted(set(got.gains) - set(gains))
    why = (f"{', '.join(loose)} not known to within {SHARE_STD:g} in run {got.run_id}: "
           "nominal" if loose else "")
    return VendorModel(asked, got, gains or None, why)


@dataclass
class Competition:
    """The platform run and, for the seed's Table 2, each controller alone."""

    platform: RunResult
    alone: dict[str, RunResult]
    #: the signature status of every requested plugin, and the ones that were not run
    signatures: dict[str, Verdict] = field(default_factory=dict)
    refused: dict[str, str] = field(default_factory=dict)
    #: the conformance outcome of every vendor checked at admission (empty: not checked)
    conformance: dict[str, str] = field(default_factory=dict)
    #: the stability guard: every admitted loop's step response, the switching interval and
    #: the verdict (``checked`` False: not measured; docs/stability.md)
    stability: Stability = field(default_factory=lambda: not_checked("no conformance checks"))
    #: the platform run's id in the ledger, and the time each ledger write took
    run_id: int | None = None
    ledger_write_ns: list[int] = field(default_factory=list)
    #: the vendors saw scaled units (docs/scaling.md); the local PI never does
    scaled_for_vendors: bool = False
    #: what held around the sandboxes (None: vendors in process, --in-process)
    isolation: Isolation | None = None
    #: the model the vendors were handed
    vendor_model: VendorModel = field(default_factory=lambda: VendorModel("nominal"))


def compete(
    scenario: Scenario,
    names: Sequence[str] | None = None,
    alone: bool = True,
    progress: Callable[[str, int], None] | None = None,
    hosting: Hosting | None = None,
    ledger: Ledger | None = None,
    conformance: bool = False,
    announce: Callable[[list[str]], None] | None = None,
    plants: Callable[[int], PlantGateway] | None = None,
) -> Competition:
    """Run the platform on ``scenario`` with the named controllers (all installed by default).

    With a ``ledger``, the platform run is recorded there (the runs alone are comparisons, not
    recorded), and the vendors' ratings come from its history. With ``conformance`` (what
    ``cloudapc-market compete`` does), a vendor version not yet known to pass the conformance
    kit's hard checks is checked first (``announce`` hears which), the outcome recorded in the
    ledger, and a vendor that fails is not run; then the stability guard holds the interval
    between handovers against the slowest admitted closed loop and raises
    ``SwitchingTooFast`` (a ``ScenarioError``) before anything runs if it is too short
    (docs/stability.md). Without ``conformance``, or in process, nothing is measured and
    ``Competition.stability`` says the guard was not checked. ``plants(i)``: the plant of run
    ``i`` (0 the platform's, then each controller alone's; default the scenario's, simulated
    here), closed when the competition ends."""
    shared, spec = vendor_model(scenario, ledger)
    hosting = hosting_for(scenario, hosting)
    isolated = None if hosting.in_process else isolation(hosting.sandbox)  # fails closed
    a = admit_controllers(scenario, names, hosting, ledger, conformance, announce)
    chosen, plugins, signatures, refused, checked = (a.chosen, a.plugins, a.signatures,
                                                     a.refused, a.checked)
    stability = a.stability

    labels, groups = _open_groups(chosen, alone, spec, hosting, plugins, refused)
    gateways: list[PlantGateway | None] = [None] * len(labels)
    recorder = None
    try:
        if plants is not None:
            for i in range(len(labels)):
                gateways[i] = plants(i)
        if ledger is not None:
            recorder = ledger.begin_run(scenario, _vendor_entries(
                groups[0], plugins, signatures, refused), settings={
                    "hosting": {s.name: s.hosting for s in groups[0]},
                    "isolation": None if isolated is None else isolated.as_json(),
                    "alone": alone,
                    "scale_for_vendors": hosting.scale_for_vendors,
                    "conformance": checked if conformance and not hosting.in_process
                    else "not checked",
                    "stability": stability.as_json(),
                    "vendor_model": shared.as_json()})
    except BaseException:
        _close(groups, gateways)
        raise

    def one(label: str, sessions: list[Session]) -> RunResult:
        return _run_one(scenario, spec, label, sessions, ledger, recorder, progress,
                        gateways[labels.index(label)])

    try:
        if hosting.in_process:  # all in this process: threads would only share one core
            results = [one(label, g) for label, g in zip(labels, groups, strict=True)]
        else:  # the runs are independent and their vendors compute in their own processes
            with ThreadPoolExecutor(max_workers=len(labels)) as pool:
                futures = [pool.submit(one, label, g)
                           for label, g in zip(labels, groups, strict=True)]
                results = [f.result() for f in futures]
    finally:
        _close(groups, gateways)
    return Competition(platform=results[0], alone=dict(zip(labels[1:], results[1:], strict=True)),
                       signatures=signatures, refused=refused, conformance=checked,
                       stability=stability,
                       run_id=None if recorder is None else recorder.run_id,
                       ledger_write_ns=[] if recorder is None else recorder.write_ns,
                       scaled_for_vendors=hosting.scale_for_vendors, isolation=isolated,
                       vendor_model=shared)


def _close(groups: list[list[Session]], gateways: list[PlantGateway | None]) -> None:
    for group in groups:
        close_sessions(group)
    for g in gateways:
        if g is not None:
            g.close()


def _open_groups(chosen: list[str], alone: bool, spec: PlantSpec, hosting: Hosting,
                 plugins: dict[str, PluginEntry], refused: dict[str, str]
                 ) -> tuple[list[str], list[list[Session]]]:
    """The platform's sessions and, with ``alone``, one group per controller, all started side
    by side; a plugin that cannot start is not run at all (``refused`` says why)."""
    failed: dict[str, str] = {}
    groups = open_session_groups([chosen] + ([[n] for n in chosen] if alone else []), spec,
                                 hosting, failed, plugins)
    for name, why in failed.items():
        refused[name] = f"failed to start: {why}"
    groups = [[s for s in g if s.name not in failed] for g in groups]
    labels = ["platform"] + ([n for n in chosen if n not in failed] if alone else [])
    if alone:
        groups = [groups[0]] + [g for n, g in zip(chosen, groups[1:], strict=True)
                                if n not in failed]
    return labels, groups


def _run_one(scenario: Scenario, spec: PlantSpec, label: str, sessions: list[Session],
             ledger: Ledger | None, recorder: RunRecorder | None,
             progress: Callable[[str, int], None] | None, plant: PlantGateway | None = None
             ) -> RunResult:
    """One run of a competition: the platform's (recorded, with ``recorder``) or a controller
    alone (``label``), its sessions (started with ``spec``, and restarted so) closed at the
    end."""
    tick = None if progress is None else (lambda k: progress(label, k))
    try:
        if label != "platform":
            return run(scenario, sessions, initial=label, compete=False, progress=tick,
                       spec=spec, plant=plant)
        if recorder is None or ledger is None:  # no ratings, but a prediction still chooses
            return run(scenario, sessions, first_controller(scenario, sessions, RatingBook()),
                       progress=tick, spec=spec, plant=plant)
        book = RatingBook(ledger.histories())
        try:
            result = run(scenario, sessions, first_controller(scenario, sessions, book),
                         progress=tick, recorder=recorder, ratings=book, spec=spec,
                         plant=plant)
        except BaseException as exc:
            with contextlib.suppress(Exception):  # the error that stopped it comes first
                recorder.end("failed", f"{type(exc).__name__}: {exc}")
            raise
        recorder.end("finished", sse_total=result.sse_total, wall_s=result.wall_s)
        return result
    finally:
        close_sessions(sessions)


def first_controller(scenario: Scenario, sessions: Sequence[Session], book: RatingBook) -> str:
    """Who holds the first horizon (``[selector] first``, docs/selection.md): the local PI, as
    in the seed; by ``"rating"``, the running vendor with the best rating in the ledger, if it
    is above a new vendor's (``NEUTRAL``) and the site's ``min_rating`` (a tie: the first in
    the run's order; no vendor has such a record: the local PI); by ``"predict"``, the one the
    predictive selection picks on copies of every controller (``predict/first.py``)."""
    if scenario.selector.first == "local-pi":
        return LOCAL_PI_NAME
    if scenario.selector.first == "predict":  # predict builds on runtime: imported when used
        from cloudapc.predict.first import first_by_prediction
        return first_by_prediction(scenario, sessions, book)[0]
    least = max(NEUTRAL, scenario.selector.min_rating or 0.0)
    rated = [(book.rating(s.name), s.name) for s in sessions if s.name != LOCAL_PI_NAME]
    best = max((r for r in rated if r[0] > least), key=lambda r: r[0], default=None)
    return LOCAL_PI_NAME if best is None else best[1]


def _vendor_entries(sessions: Sequence[Session], plugins: dict[str, PluginEntry],
                    signatures: dict[str, Verdict], refused: dict[str, str]) -> list[VendorEntry]:
    """The ledger's rows for every controller requested: the ones that run, and the refused."""
    out = []
    running = {s.name: s for s in sessions}
    for name in [LOCAL_PI_NAME, *plugins]:
        s, plugin, verdict = running.get(name), plugins.get(name), signatures.get(name)
        info = None if s is None else s.info
        if plugin is None:  # the site's own controller
            status, distribution, version = "site", "cloudapc", info.version if info else None
        else:
            status = verdict.status if verdict is not None else "not checked"
            distribution, version = plugin.distribution, plugin.version
        signer = verdict.vendor if verdict is not None else None
        out.append(VendorEntry(
            name=name, signature_status=status,
            signature_reason=verdict.reason if verdict is not None else "",
            distribution=distribution, version=version,
            # the site names itself; a vendor is who its signing key says, never what it
            # claims in its ControllerInfo (an unsigned plugin has no vendor on record)
            vendor=(info.vendor if info else None) if plugin is None else signer,
            key_id=verdict.key_id if verdict is not None else None,
            price=info.price if info else None, currency=info.currency if info else None,
            hosting=s.hosting if s is not None else None,
            admitted=s is not None, refused_reason=refused.get(name)))
    return out
