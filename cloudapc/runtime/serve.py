"""The cloud platform as a service (``cloudapc-market serve``, docs/deployment.md): for each site
that dials in over the link, its competition, the cloud's half of the loop
(``cloud.py``) answering the site's reports one sample at a time.

A site's hello starts its run: controllers admitted and started as ``compete`` admits them
(signatures, the trust store, isolation that fails closed), the ledger's record of it begun. A
site that comes back to a cloud that still holds its run (the link was down) carries on where
the cloud stopped, and reports the samples the cloud missed first; a cloud that restarted has
lost its runs, so a site that comes back to it starts a new one from the sample it is at, under
its local PI until the first horizon's end. A run ends with the site's last report, or as
failed when the site starts another.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

from cloudapc.ledger import Ledger, RatingBook, RunRecorder
from cloudapc.link.messages import Hello, Refused, Report
from cloudapc.market import Session
from cloudapc.records import CloudMove
from cloudapc.runtime.admission import admit_controllers, hosting_for
from cloudapc.runtime.cloud import CloudLoop
from cloudapc.runtime.competition import (
    _open_groups,
    _vendor_entries,
    first_controller,
    vendor_model,
)
from cloudapc.runtime.records import RunResult
from cloudapc.runtime.sessions import Hosting, close_sessions
from cloudapc.scenarios import Scenario
from cloudapc.site import LOCAL_PI_NAME

log = logging.getLogger("cloudapc.serve")


@dataclass
class SiteRun:
    """One site's run in the cloud: its loop, sessions and ledger record, and the sample it
    wants next."""

    site: str
    alone: str | None
    loop: CloudLoop
    sessions: list[Session]
    recorder: RunRecorder | None
    next_k: int
    lock: threading.Lock = field(default_factory=threading.Lock)
    over: bool = False  # its last report answered: the run ends once the answer is out


class CloudService:
    """The competitions of the sites that run ``scenario``, for :class:`CloudListener`.
    ``names``: the controllers to run (default every installed one the platform may run);
    ``finished``: called with each run that ends with its site's last report."""

    def __init__(self, scenario: Scenario, names: list[str] | None = None,
                 hosting: Hosting | None = None, ledger: Ledger | None = None,
                 finished: Callable[[str, RunResult], None] | None = None) -> None:
        self.scenario, self.names, self.ledger = scenario, names, ledger
        self.hosting = hosting_for(scenario, hosting)
        self.finished = finished
        self.runs: dict[str, SiteRun] = {}
        self.lock = threading.Lock()  # over the runs (each run has its own, for its samples)
        self.hellos: dict[str, threading.Lock] = {}  # one hello of a site at a time

    def hello(self, site: str, hello: Hello) -> int:
        if hello.scenario != self.scenario.name:
            raise Refused(f"it runs scenario {hello.scenario!r}, this cloud "
                          f"{self.scenario.name!r}")
        with self.lock:
            one_at_a_time = self.hellos.setdefault(site, threading.Lock())
        with one_at_a_time:  # a site that dials again while its run starts waits for it
            return self._hello(site, hello)

    def _hello(self, site: str, hello: Hello) -> int:
        with self.lock:
            run = self.runs.get(site)
        if run is None and hello.k >= self.scenario.n_samples:
            raise Refused(f"its run is over (sample {hello.k}) and this cloud holds none")
        if run is not None:
            with run.lock:  # its old connection may still be in a sample
                if run.alone == hello.alone and run.next_k <= hello.k and hello.k > 0:
                    log.info("site %s: back at sample %d, its run goes on from %d", site,
                             hello.k, run.next_k)
                    return run.next_k
                with self.lock:
                    self.end(run, "failed", f"the site started again at sample {hello.k}")
        new = self.start(site, hello)  # admission and sandboxes: seconds, outside the locks
        with self.lock:
            self.runs[site] = new
        return hello.k

    def start(self, site: str, hello: Hello) -> SiteRun:
        """A new run for ``site`` from sample ``hello.k``."""
        sc, ledger = self.scenario, self.ledger
        if hello.alone is not None and self.names is not None and hello.alone not in (
                LOCAL_PI_NAME, *self.names):
            raise Refused(f"it asks for {hello.alone!r} alone, which this cloud does not run")
        shared, spec = vendor_model(sc, ledger)
        names = self.names if hello.alone is None else [hello.alone]
        a = admit_controllers(sc, names, self.hosting, ledger)
        _, groups = _open_groups(a.chosen, False, spec, self.hosting, a.plugins, a.refused)
        sessions = groups[0]
        for name, why in a.refused.items():
            log.warning("site %s: %s not run: %s", site, name, why)
        if hello.alone is not None and hello.alone not in {s.name for s in sessions}:
            close_sessions(sessions)
            raise Refused(f"{hello.alone} cannot run: {a.refused.get(hello.alone, 'unknown')}")
        recorder = None
        book = RatingBook(ledger.histories()) if ledger is not None else RatingBook()
        try:
            if ledger is not None and hello.alone is None:
                recorder = ledger.begin_run(sc, _vendor_entries(
                    sessions, a.plugins, a.signatures, a.refused), settings={
                        "site": site, "from_sample": hello.k,
                        "hosting": {s.name: s.hosting for s in sessions},
                        "vendor_model": shared.as_json()})
            if hello.alone is not None:
                initial, compete = hello.alone, False
            elif hello.k == 0:
                initial, compete = first_controller(sc, sessions, book), True
            else:  # the site comes back under its local PI: the selector decides at the end
                initial, compete = LOCAL_PI_NAME, True
            loop = CloudLoop(sc, sessions, initial, compete, recorder, book, spec,
                             start=hello.k, oracle=hello.pace == "stepped")
            if hello.k > 0:  # the site has its local PI in control since it lost the link
                loop.arbiter.resume_under_local_pi(loop.start)
        except BaseException:
            close_sessions(sessions)
            raise
        log.info("site %s: a run from sample %d with %s", site, hello.k,
                 ", ".join(s.name for s in sessions))
        return SiteRun(site, hello.alone, loop, sessions, recorder, hello.k)

    def answer(self, site: str, report: Report) -> CloudMove | None:
        with self.lock:
            run = self.runs.get(site)
        if run is None:
            raise Refused("a report before any hello started a run")
        with run.lock:  # a site's new connection may race its old one
            loop = run.loop
            rep = report.site_report(loop.dt)
            if rep.k != run.next_k:
                raise Refused(f"a report for sample {rep.k}, this run wants {run.next_k}")
            a = rep.acted
            if rep.k > loop.start and (a is None or a.k != rep.k - 1
                                       or not loop.knows(a.controller)):
                raise Refused(f"a report for sample {rep.k} that does not say what the site "
                              f"did over sample {rep.k - 1} with a controller of this run")
            if len(rep.y) != loop.model.n_y or len(rep.u_prev) != loop.model.n_u:
                raise Refused(f"a report of {len(rep.y)} outputs and {len(rep.u_prev)} inputs, "
                              f"the plant has {loop.model.n_y} and {loop.model.n_u}")
            try:
                move = loop.sample(rep)
            except BaseException as exc:
                with self.lock:
                    self.end(run, "failed", f"{type(exc).__name__}: {exc}")
                raise
            run.next_k = rep.k + 1
            if rep.k < loop.N:
                return move
            run.over = True  # the run's end is a message: the ledger's record waits for it
            return CloudMove(rep.k, loop.active, None, "the run is over")

    def settle(self, site: str) -> None:
        with self.lock:
            run = self.runs.get(site)
        if run is None:
            return
        with run.lock:
            try:
                if not run.over:
                    run.loop.recorder.settle()
                    return
                result = run.loop.result()  # the last horizon into the ledger
            except Exception as exc:  # the ledger could not take it: the run cannot go on
                with self.lock:
                    self.end(run, "failed", f"the ledger: {type(exc).__name__}: {exc}")
                return
            with self.lock:
                self.end(run, "finished", result=result)
        if self.finished is not None:
            self.finished(site, result)

    def end(self, run: SiteRun, status: str, why: str = "",
            result: RunResult | None = None) -> None:
        """``run`` over: its sessions stopped and its ledger record closed."""
        if self.runs.get(run.site) is run:
            del self.runs[run.site]
        close_sessions(run.sessions)
        if run.recorder is not None:
            with contextlib.suppress(Exception):
                if result is not None:
                    run.recorder.end(status, sse_total=result.sse_total, wall_s=result.wall_s)
                else:
                    run.recorder.end(status, why)
        log.info("site %s: run %s%s", run.site, status, f": {why}" if why else "")

    def close(self) -> None:
        with self.lock:
            for run in list(self.runs.values()):
                self.end(run, "failed", "the cloud stopped")
