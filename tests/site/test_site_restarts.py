"""Thirty cloud restarts at random moments of one stepped run (issue 26): the site's half and
the cloud's half joined by the real link (TLS on 127.0.0.1), the cloud stopped and started
again on the same port with its ledger 30 times, at seeded random samples, from a thread of its
own (so a restart lands anywhere in an exchange: before a report, while the cloud computes a
move, while it writes a horizon). Every restart is taken up within a bounded number of samples,
the ledger verifies after each, and the plant never gets a move outside its bounds and rate
limits. Vendors run in process here: what is held is the link and the runs, not the sandbox."""

from __future__ import annotations

import random
import threading
import time
from pathlib import Path

import numpy as np
from site_processes import free_port, keys, short_case_study

from cloudapc.ledger import Ledger
from cloudapc.link.certs import CLOUD_NAME, identity_in, site_name
from cloudapc.link.channel import SiteLink
from cloudapc.link.listener import CloudListener
from cloudapc.link.site import RemoteLink
from cloudapc.runtime.serve import CloudService
from cloudapc.runtime.sessions import Hosting
from cloudapc.scenarios import Scenario, load_scenario
from cloudapc.site import simulated
from cloudapc.site.loop import SiteLoop

RESTARTS = 30
#: while the link is down the site lives a sample every DOWN_S (as a plant's clock would pace
#: it); a dial takes at most DIAL_S (one that reached the stopped cloud's socket as it closed
#: hangs that long: seen), so a restart is taken up within two dials and their redials
DOWN_S = 0.01
DIAL_S = 3.0
BOUND = round(2 * (DIAL_S + 0.1) / DOWN_S)


class Cloud:
    """The cloud's process, in this one: a service on ``port`` over ``ledger``, stopped and
    started again as a restart does (its runs lost, the ledger closed and opened again)."""

    def __init__(self, scenario: Scenario, ops: Path, ledger: Path, port: int) -> None:
        self.scenario, self.ledger_path, self.port = scenario, ledger, port
        self.me = identity_in(ops, CLOUD_NAME)
        self.verified: list[bool] = []
        self.start()

    def start(self) -> None:
        self.ledger = Ledger(self.ledger_path)
        self.service = CloudService(self.scenario, ["inverse", "lmpc"], Hosting(in_process=True),
                                    self.ledger)
        for _ in range(100):  # the port the stopped cloud held, free again at once or soon
            try:
                self.listener = CloudListener("127.0.0.1", self.port, self.me, {"tank"},
                                              self.service).start()
                return
            except OSError:
                time.sleep(0.05)
        raise AssertionError(f"port {self.port} not free again")

    def stop(self) -> None:
        self.listener.close()
        self.service.close()
        self.ledger.close()
        with Ledger(self.ledger_path, readonly=True) as book:
            ok, problems = book.verify()
        self.verified.append(bool(ok) and not problems)

    def restart(self) -> None:
        self.stop()
        self.start()


def test_thirty_cloud_restarts_each_resume_and_leave_a_ledger_that_verifies(
        tmp_path: Path) -> None:
    path = short_case_study(tmp_path, 6.0)
    sc = load_scenario(path)
    N = sc.n_samples
    ops = keys(tmp_path / "ops", "tank")
    port = free_port()
    cloud = Cloud(sc, ops, tmp_path / "ledger.db", port)
    link = RemoteLink(SiteLink(f"wss://127.0.0.1:{port}", identity_in(ops, site_name("tank")),
                               "tank", sc.name, open_timeout_s=DIAL_S), 30.0, redial_s=0.02,
                      last_k=N, end_wait_s=30.0)
    link.connect(0, 30.0)
    plant = simulated(sc.model, sc.true_plant, sc.disturbance_samples(),
                      sc.disturbance_measured, sc.faults)
    site = SiteLoop(sc, plant, link)
    rng = random.Random(26)
    at = sorted(rng.sample(range(50, N - 2 * BOUND), RESTARTS))
    k_now = [0]
    restarted: list[int] = []

    def restarter() -> None:
        for target in at:
            while k_now[0] < target:
                time.sleep(0.0005)
            time.sleep(rng.uniform(0.0, 0.004))  # anywhere in that sample's exchange
            restarted.append(k_now[0])
            cloud.restart()

    thread = threading.Thread(target=restarter, daemon=True)
    thread.start()
    up: list[bool] = []
    try:
        for k in range(N):
            k_now[0] = k
            site.sample(k)
            up.append(link.up)
            if not link.up:
                time.sleep(DOWN_S)
        thread.join(timeout=120)
        site.finish()
        delivered = link.flush(30.0)
    finally:
        link.close()
        cloud.stop()
    assert not thread.is_alive() and len(restarted) == RESTARTS
    assert delivered and not link.kept
    assert len(cloud.verified) == RESTARTS + 1 and all(cloud.verified), cloud.verified
    gaps = []
    for k_r in restarted:  # each restart: the link lost within a few samples, back in the bound
        lost = next((k for k in range(k_r, min(k_r + 20, N)) if not up[k]), None)
        if lost is None:  # it fell in the gap of the restart before: nothing more to lose
            assert not up[k_r - 1] or any(not u for u in up[k_r - 20:k_r]), k_r
            continue
        back = next((k for k in range(lost, N) if up[k]), None)
        assert back is not None and back - lost <= BOUND, (k_r, lost, back)
        gaps.append(back - lost)
    assert len(gaps) >= RESTARTS // 2, gaps  # most restarts were seen as a loss and came back
    u = np.vstack([sc.model.u_nominal, site.record.U])
    assert np.all(np.isfinite(u))
    assert np.all(u >= sc.model.u_min - 1e-9) and np.all(u <= sc.model.u_max + 1e-9)
    assert np.all(np.abs(np.diff(u, axis=0)) <= sc.model.du_max + 1e-9)
    with Ledger(tmp_path / "ledger.db", readonly=True) as book:
        runs = book.runs()
        ok, problems = book.verify()
    assert ok and not problems
    # a run for every restart the site came back to (one in the gap of another takes none)
    assert len(runs) >= RESTARTS // 2 and runs[-1]["status"] == "finished"
    assert all(r["status"] in ("failed", "incomplete") for r in runs[:-1]), runs
