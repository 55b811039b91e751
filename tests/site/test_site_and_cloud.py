"""The site and the cloud as separate processes (issue 15): the plant served on OPC UA
(``plant serve``), the site process (``site``) reading and moving it, the cloud process
(``serve``) running the competition, joined by the link over TLS on 127.0.0.1.

Stepped, a run through the three processes is ``compete``'s to 1e-9 (Tables 2 and 3). In real
time the site keeps every sample on time; a cloud that is killed or frozen leaves the plant
under the site's local PI within the sample, and the competition resumes, with a handover only at
a horizon's end, once the cloud is back."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from site_processes import (
    ROOT,
    cloud,
    command,
    finished,
    free_port,
    horizons_in,
    keys,
    plant,
    plant_map,
    short_case_study,
    site,
    stop,
    wait_until,
)

from cloudapc.ledger import Ledger
from cloudapc.ledger.views import run as run_view
from cloudapc.runtime import Competition
from cloudapc.scenarios import load_scenario
from cloudapc.site import LOCAL_PI_NAME

CASE_STUDY = load_scenario()
#: what the site itself records (the rest of a run's events are the cloud's)
SITE_EVENTS = {"site-fault", "fault-cleared", "fallback", "clamp", "output-bound"}


def scenario_samples_per_horizon(path: Path) -> int:
    return load_scenario(path).horizon_samples


def _site_events(events: list[Any]) -> list[tuple[int, str, str]]:
    return [(e.k, e.kind, e.controller) for e in events if e.kind in SITE_EVENTS]


def test_a_stepped_run_through_the_three_processes_is_competes(
        two_hours: tuple[Path, Competition], tmp_path: Path) -> None:
    """The case study's first two hours through plant server, site and cloud processes: the
    platform's run and each controller's run alone (a site each, on a copy of the plant of its
    own) give the figures of ``compete`` in one process: Table 2 from the sites' records, Table
    3 from the cloud's ledger. A dozen processes share two cores here: the sandboxes'
    wall-clock backstop (1 s, far above an honest tick) is raised so that a tick the machine
    starves is not called a timeout; it changes no figure while it does not fire."""
    path, case_study = two_hours
    assert len(set(case_study.platform.active)) >= 3  # the plant changes hands in the cut
    alone = list(case_study.alone)
    names = ["tank"] + [f"tank-{n}" for n in alone]
    ops = keys(tmp_path / "ops", *names)
    ledger = tmp_path / "ledger.db"
    scenario = str(path)
    plant_proc, plant_url = plant("--stepped", "--instances", str(len(names)), "--scenario",
                                  scenario)
    cloud_proc, cloud_url = cloud(ops, ledger, names, "--scenario", scenario,
                                  log=tmp_path / "cloud.log")
    sites = []
    try:
        for i, name in enumerate(names):
            extra = ["--instance", str(i), "--scenario", scenario] + (
                ["--alone", alone[i - 1]] if i else [])
            sites.append(site(ops, name, plant_url, cloud_url, tmp_path / f"{name}.json",
                              *extra))
        records = [finished(p, tmp_path / f"{n}.json", 900) for p, n in zip(sites, names,
                                                                            strict=True)]
    finally:
        stop(*sites, cloud_proc, plant_proc)
    runs = [("platform", case_study.platform, records[0])] + [
        (n, case_study.alone[n], r) for n, r in zip(alone, records[1:], strict=True)]
    for label, want, got in runs:  # Table 2, and every sample under it
        np.testing.assert_allclose(got["y"], want.y, rtol=0, atol=1e-9, err_msg=label)
        np.testing.assert_allclose(got["u"], want.u, rtol=0, atol=1e-9, err_msg=label)
        assert got["active"] == want.active, label
        assert [(k, kind, c) for k, kind, c, _ in got["events"]] == _site_events(want.events)
        assert got["sse_total"] == pytest.approx(want.sse_total, rel=1e-9), label
    with Ledger(ledger, readonly=True) as book:  # Table 3: the platform's run, recorded
        (recorded,) = book.runs()
        view = run_view(book, recorded["id"])
    assert view["run"]["status"] == "finished"
    p = case_study.platform
    assert len(view["horizons"]) == len(p.horizons)
    for got_h, want_h in zip(view["horizons"], p.horizons, strict=True):
        assert (got_h["winner"], got_h["active"]) == (want_h.winner, want_h.active)
        assert set(got_h["scores"]) == set(want_h.scores)
        for name, s in want_h.scores.items():
            assert got_h["scores"][name]["total"] == pytest.approx(s.total, rel=1e-9,
                                                                   abs=1e-12)
            assert got_h["scores"][name]["eligible"] == s.eligible
        assert want_h.oracle is not None and got_h["oracle"] is not None
        assert got_h["oracle"]["winner"] == want_h.oracle.winner


def _bounded(scenario: Any, u: np.ndarray) -> None:
    """Every move the plant got is finite, within the MV bounds and the rate limits."""
    m = scenario.model
    assert np.all(np.isfinite(u))
    assert np.all(u >= m.u_min - 1e-9) and np.all(u <= m.u_max + 1e-9)
    steps = np.abs(np.diff(np.vstack([m.u_nominal, u]), axis=0))
    assert np.all(steps <= m.du_max + 1e-6)


def test_a_cloud_frozen_then_killed_leaves_the_plant_under_the_local_pi_and_comes_back(
        tmp_path: Path) -> None:
    """Real time, 0.1 s a sample, four horizons. After the first horizon the cloud is frozen
    (SIGSTOP) for a second: the site's watchdog gives the plant to the local PI within the
    sample, and the vendor gets it back only at a horizon's end. After the second it is killed
    (SIGKILL) and started again: the local PI keeps the plant, the site dials the new cloud,
    whose run starts where the site is and hands the plant over at a horizon's end. Every move
    the plant got was finite and within bounds; the ledger holds every finished horizon and
    verifies."""
    scenario_path = short_case_study(tmp_path, 2.0)
    scenario = load_scenario(scenario_path)
    Ne, N = scenario.horizon_samples, scenario.n_samples
    ops = keys(tmp_path / "ops", "tank")
    ledger, log = tmp_path / "ledger.db", tmp_path / "cloud.log"
    plant_proc, plant_url = plant("--scenario", str(scenario_path), "--speed", "72")
    cloud_proc, cloud_url = cloud(ops, ledger, ["tank"], "--scenario", str(scenario_path),
                                  log=log)
    port = int(cloud_url.rsplit(":", 1)[1])
    site_proc = site(ops, "tank", plant_url, cloud_url, tmp_path / "tank.json",
                     "--scenario", str(scenario_path), "--redial", "0.3")

    try:
        wait_until("the first horizon in the ledger", lambda: horizons_in(ledger) >= 1, 120)
        # ten samples on: the first horizon's winner drives (frozen at the handover itself, the
        # cloud could stop before the site saw the winner's first move, with the local PI
        # still in control: no fallback to see; found on a loaded machine)
        time.sleep(1.0)
        os.kill(cloud_proc.pid, signal.SIGSTOP)
        time.sleep(1.0)  # ten samples without a word from the cloud
        os.kill(cloud_proc.pid, signal.SIGCONT)
        wait_until("the second horizon in the ledger", lambda: horizons_in(ledger) >= 2, 120)
        cloud_proc.send_signal(signal.SIGKILL)
        cloud_proc.wait(timeout=30)
        cloud_proc, _ = cloud(ops, ledger, ["tank"], "--scenario", str(scenario_path),
                              port=port, log=log)
        record = finished(site_proc, tmp_path / "tank.json", 300)
    finally:
        stop(site_proc, cloud_proc, plant_proc)
    active, events = record["active"], record["events"]
    assert len(active) == N
    _bounded(scenario, np.array(record["u"]))
    falls = [(k, detail) for k, kind, _, detail in events if kind == "fallback"]
    said = [e for e in events if not e[3].startswith("actuator on")]
    changes = [(k, a) for k, a in enumerate(active) if k == 0 or a != active[k - 1]]
    why = f"events: {said}; the plant's hands: {changes}"
    lost = [k for k, kind, _, d in events
            if kind == "site-fault" and d.startswith("link to the cloud lost")]
    assert len(lost) == 1 and 2 * Ne <= lost[0] < 3 * Ne, why  # the kill, said as a drop
    assert falls and Ne <= falls[0][0] < 2 * Ne, why
    frozen = falls[0][0]  # frozen, no move came by the deadline
    assert "watchdog: no move from" in falls[0][1] and "by the deadline" in falls[0][1], why
    starts = [frozen]
    if active[lost[0] - 1] != LOCAL_PI_NAME:  # a vendor drove when the cloud was killed
        killed, detail = falls[-1]  # (on a loaded machine the local PI may have had it then)
        assert killed in (lost[0] - 1, lost[0]), why
        assert detail.startswith("link to the cloud lost"), why
        starts.append(killed)
    for start in starts:  # the local PI from the fault to a horizon's end at least
        back = next(k for k in range(start, N) if active[k] != LOCAL_PI_NAME)
        assert back % Ne == 0, (start, back, why)
        assert set(active[start:back]) == {LOCAL_PI_NAME}
    assert active[-1] != LOCAL_PI_NAME  # the competition resumed after the restart
    assert any(kind == "site-fault" and "link to the cloud lost" in d
               for _, kind, _, d in events)
    assert any(kind == "fault-cleared" and "link to the cloud back" in d
               for _, kind, _, d in events)
    with Ledger(ledger, readonly=True) as book:
        runs = {r["id"]: r for r in book.runs()}
        verified, problems = book.verify()
        first, second = (run_view(book, i) for i in sorted(runs))
    assert problems == [] and verified
    assert first["run"]["status"] == "incomplete"  # killed: its finished horizons kept
    assert [h["index"] for h in first["horizons"]] == [0, 1]
    assert second["run"]["status"] == "finished"
    assert [h["index"] for h in second["horizons"]] == [2, 3]
    assert second["run"]["settings"]["from_sample"] > 2 * Ne


def test_in_real_time_every_sample_is_on_time(tmp_path: Path) -> None:
    """A horizon at 0.2 s a sample (36 times the surge tank's pace; the watchdog half a sample):
    the site keeps pace (no alarm, exit status 0) and the plant got every move while its sample
    was current. The machine is shared with the rest of the suite on the other core: at 0.1 s a
    sample a burst of its load (seen twice in CI: 16 and 30 samples in a row) made the cloud
    miss its deadline; a stall of the machine's own still shows as late samples, and then only
    those samples may lack their move: no fallback, refusal or resend away from them."""
    scenario_path = short_case_study(tmp_path, 0.5)
    ops = keys(tmp_path / "ops", "tank")
    plant_proc, plant_url = plant("--scenario", str(scenario_path), "--speed", "36")
    cloud_proc, cloud_url = cloud(ops, tmp_path / "ledger.db", ["tank"], "--scenario",
                                  str(scenario_path), log=tmp_path / "cloud.log")
    try:
        record = finished(site(ops, "tank", plant_url, cloud_url, tmp_path / "tank.json",
                               "--scenario", str(scenario_path)), tmp_path / "tank.json", 300)
    finally:
        stop(cloud_proc, plant_proc)
    assert record["pace"] == "realtime" and record["period_s"] == pytest.approx(0.2)
    assert record["kept_pace"] and record["pace_alarms"] == 0
    N = load_scenario(scenario_path).n_samples
    behind = record["behind"]
    assert len(behind) <= 25 and record["late"] <= 25 + len(behind), (record["late"], behind)
    near = {k + d for k in behind for d in range(-2, 3)}  # a stall's samples, and their edges
    events = record["events"]
    assert all(k in near for k, kind, _, _ in events if kind in ("fallback", "late")), events
    assert len(record["round_ns"]) >= N + 1 - len(near)  # a move every other sample
    # the run's end is a message: no resend of the last report, no refusal on either side
    cloud_log = (tmp_path / "cloud.log").read_text(encoding="utf-8")
    if not behind:
        assert record["late"] == 0 and len(record["round_ns"]) == N + 1
        assert "refused" not in record["stderr"], record["stderr"]
        assert "refused" not in cloud_log, cloud_log
    assert "stale" not in cloud_log and "did not get the run's last" not in record["stderr"]


def test_a_site_that_cannot_keep_its_plant_s_pace_raises_the_alarm_and_fails(
        tmp_path: Path) -> None:
    """A plant in real time at 2 ms a sample, which no site process here can keep (a read, a
    round trip to the cloud and a write each sample), the site's watchdog 1 s (so that vendors'
    moves do arrive: without the alarm a vendor would take the plant at the first horizon's
    end): every sample begun late is an event, the pace alarm hands the plant to the local PI
    in the sample it is raised, the cloud hands it to no vendor while it stands, and the site
    ends with status 3 and one line saying so."""
    scenario_path = short_case_study(tmp_path, 1.0)
    ops = keys(tmp_path / "ops", "tank")
    plant_proc, plant_url = plant("--scenario", str(scenario_path), "--speed", "3600")
    cloud_proc, cloud_url = cloud(ops, tmp_path / "ledger.db", ["tank"], "--scenario",
                                  str(scenario_path), log=tmp_path / "cloud.log")
    out = tmp_path / "tank.json"
    try:
        proc = site(ops, "tank", plant_url, cloud_url, out, "--scenario", str(scenario_path),
                    "--deadline", "1")
        _, err = proc.communicate(timeout=300)
    finally:
        stop(cloud_proc, plant_proc)
    assert proc.returncode == 3, err[-3000:]
    lines = err.strip().splitlines()
    assert lines[-1].startswith("site: the run was not kept in real time: "), lines[-3:]
    assert "Traceback" not in err
    record = json.loads(out.read_text(encoding="utf-8"))
    assert not record["kept_pace"] and record["pace_alarms"] >= 1
    late = [k for k, kind, _, _ in record["events"] if kind == "late"]
    assert len(late) == len(record["behind"]) > 0
    raised = [k for k, kind, _, d in record["events"] if kind == "site-fault"
              and d.startswith("pace: ")]
    assert raised and record["period_s"] == pytest.approx(0.002)
    cleared = [k for k, kind, _, d in record["events"] if kind == "fault-cleared"
               and d.startswith("pace: ")]
    active = record["active"]
    end = cleared[0] if cleared else len(active)
    # from the alarm on the local PI drives: no vendor was handed the plant while it stood
    assert set(active[raised[0]:end]) == {LOCAL_PI_NAME}, (raised, cleared)
    Ne = scenario_samples_per_horizon(scenario_path)
    assert raised[0] < Ne <= end  # a horizon's end passed while it stood: held, not handed


def test_a_site_with_a_key_the_cloud_does_not_trust_moves_nothing(tmp_path: Path) -> None:
    """Its certificate signed by another authority: the cloud refuses it at the handshake and
    logs why, the site says so in one line and never writes to the plant."""
    ops = keys(tmp_path / "ops")
    stranger = keys(tmp_path / "stranger", "tank")
    (stranger / "ca.pem").write_bytes((ops / "ca.pem").read_bytes())  # trusts the operator
    plant_proc, plant_url = plant("--stepped")
    log = tmp_path / "cloud.log"
    cloud_proc, cloud_url = cloud(ops, tmp_path / "ledger.db", ["tank"], log=log)
    from asyncua import sync

    from cloudapc.site.opcua import PLANT_URI, served_map
    try:
        with sync.Client(plant_url) as client:
            nodes = served_map(CASE_STUDY.model, client.get_namespace_index(PLANT_URI), True)
            commands = [client.get_node(nodes.inputs[s.name]) for s in CASE_STUDY.model.inputs]
            before = [c.read_data_value().ServerTimestamp for c in commands]
            proc = site(stranger, "tank", plant_url, cloud_url, tmp_path / "tank.json",
                        "--connect-timeout", "1")
            _, err = proc.communicate(timeout=120)
            after = [c.read_data_value().ServerTimestamp for c in commands]
            at = client.get_node(nodes.sample).read_value()
    finally:
        stop(cloud_proc, plant_proc)
    assert proc.returncode == 2
    assert err.strip().splitlines()[-1].startswith("cloudapc-market: error: site: cannot "
                                                   "reach the cloud"), err
    assert after == before and at == 0  # no command written, no step taken
    assert "TLS handshake failed" in log.read_text(encoding="utf-8")


def test_a_plant_known_by_its_map_runs_on_the_sites_own_clock_and_is_dialled_again(
        tmp_path: Path) -> None:
    """A plant the site knows only by a mapping file (no counter, no Step, no truth; here the
    simulated one in real time, read through its node ids): the site keeps the pace with its
    own clock and the cloud scores on its checked readings. The plant's server is killed after
    the first horizon and started again a second later: the site finds every reading gone at
    once, gives the plant to the local PI, writes nothing while it cannot read, dials it again
    and goes on; every move within bounds."""
    scenario_path = short_case_study(tmp_path, 1.5)
    scenario = load_scenario(scenario_path)
    Ne = scenario.horizon_samples
    ops = keys(tmp_path / "ops", "tank")
    plant_port = free_port()
    plant_proc, plant_url = plant("--scenario", str(scenario_path), "--speed", "72",
                                  port=plant_port)
    mapping = plant_map(tmp_path / "plant.toml", plant_url)
    ledger = tmp_path / "ledger.db"
    cloud_proc, cloud_url = cloud(ops, ledger, ["tank"], "--scenario", str(scenario_path),
                                  log=tmp_path / "cloud.log")

    proc = subprocess.Popen(command("site", "--keys", str(ops), "--name", "tank",
                                    "--plant-map", str(mapping), "--speed", "72", "--redial",
                                    "0.3", "--cloud", cloud_url, "--scenario",
                                    str(scenario_path), "--out", str(tmp_path / "tank.json")),
                            cwd=ROOT, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        wait_until("the first horizon in the ledger", lambda: horizons_in(ledger) >= 1, 120)
        plant_proc.send_signal(signal.SIGKILL)
        plant_proc.wait(timeout=30)
        time.sleep(1.0)
        plant_proc, _ = plant("--scenario", str(scenario_path), "--speed", "72",
                              port=plant_port)
        record = finished(proc, tmp_path / "tank.json", 300)
    finally:
        stop(proc, cloud_proc, plant_proc)
    assert record["pace"] == "site" and record["period_s"] == pytest.approx(0.1)
    active, unread = record["active"], record["unread"]
    assert len(active) == scenario.n_samples
    _bounded(scenario, np.array(record["u"]))
    assert unread and Ne <= unread[0] < 2 * Ne and unread[-1] < unread[0] + 100, unread
    u = np.array(record["u"])
    back = unread[-1] + 1
    assert np.any(u[back + 1:] != u[back])  # it writes its moves again once the plant answers
    gone = unread[0]
    assert set(active[gone:2 * Ne]) == {LOCAL_PI_NAME}  # the local PI to the horizon's end
    said = [(k, kind, d) for k, kind, _, d in record["events"]]
    assert any(k == gone and kind == "fallback" and "site fault on" in d for k, kind, d in said)
    assert any(k == gone and kind == "site-fault" and "non-finite" in d for k, kind, d in said)
    for signal_ in ("v", "rho"):  # its checks trust the readings again
        assert any(k > unread[-1] and kind == "fault-cleared" and d.startswith(f"{signal_}:")
                   for k, kind, d in said), said
    assert "answers again" in record["stderr"]
    with Ledger(ledger, readonly=True) as book:
        (recorded,) = book.runs()
        view = run_view(book, recorded["id"])
    assert view["run"]["status"] == "finished" and len(view["horizons"]) == 3
    assert all(h["oracle"] is None for h in view["horizons"])  # no truth, no replay
    # scored on the site's checked readings: its record of the outputs is the same figure
    assert view["run"]["sse_total"] == pytest.approx(record["sse_total"], rel=1e-9)


def test_a_mapping_file_that_does_not_map_the_plant_is_one_line(tmp_path: Path) -> None:
    from cloudapc.site.mapped import MappingError, load_node_map

    m = CASE_STUDY.model
    bad = tmp_path / "plant.toml"
    for text, says in (
            ('[outputs]\nv = "ns=2;s=a"\nrho = "ns=2;s=b"\n[inputs]\nq_i = "ns=2;s=c"\n',
             r"\[inputs\] lacks q_w"),
            ('[outputs]\nv = "ns=2;s=a"\nlevel = "x"\n', r"\[outputs\] level: the plant "
                                                           r"'surge-tank' has no such output"),
            ('url = "http://x"\n', "is not opc.tcp://"),
            ('[outputs]\nv = 3\n', "maps signal names to node ids"),
            ('[pumps]\n', "unknown entries pumps")):
        bad.write_text(text, encoding="utf-8")
        with pytest.raises(MappingError, match=says):
            load_node_map(bad, m, measured=False)
