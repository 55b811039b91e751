"""An outage that ends safely (issue 26). The finding: with a plant served by an independent
OPC UA server through ``--plant-map``, the server went away for 5 s while lmpc drove; when the
plant answered again the site went on with its open-loop estimate for 5 samples, 2.5 m3 off the
real level, and the local PI, acting on it, opened both valves at full rate: the level went from
10.0 to 12.8, the worst excursion of the run, caused by the recovery; and the held command read
back as a stuck actuator.

Here the plant runs on in real time behind a relay that is cut for 5 s (50 samples at 0.1 s):
the site holds the last checked move while it cannot read, takes the readings back once two
fresh ones agree, starts the local PI again from them, and gives the plant back to the vendor
at a horizon's end; the recovery makes no excursion of its own."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import numpy as np
from site_processes import (
    ROOT,
    Relay,
    command,
    finished,
    free_port,
    horizons_in,
    keys,
    plant,
    plant_map,
    short_case_study,
    stop,
    wait_until,
)

from cloudapc.scenarios import load_scenario
from cloudapc.site import LOCAL_PI_NAME

OUTAGE_S = 5.0


def test_a_plant_away_for_5_s_comes_back_without_an_excursion_of_its_own(
        tmp_path: Path) -> None:
    scenario_path = short_case_study(tmp_path, 1.5)
    scenario = load_scenario(scenario_path)
    m, Ne = scenario.model, scenario.horizon_samples
    ops = keys(tmp_path / "ops", "tank")
    port = free_port()
    plant_proc, _ = plant("--scenario", str(scenario_path), "--speed", "72", port=port)
    relay = Relay(port)
    mapping = plant_map(tmp_path / "plant.toml", f"opc.tcp://127.0.0.1:{relay.port}/cloudapc")
    ledger = tmp_path / "ledger.db"
    from site_processes import cloud
    cloud_proc, cloud_url = cloud(ops, ledger, ["tank"], "--scenario", str(scenario_path),
                                  log=tmp_path / "cloud.log")
    proc = subprocess.Popen(command("site", "--keys", str(ops), "--name", "tank", "--plant-map",
                                    str(mapping), "--speed", "72", "--redial", "0.3",
                                    "--cloud", cloud_url, "--scenario", str(scenario_path),
                                    "--out", str(tmp_path / "tank.json")),
                            cwd=ROOT, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        wait_until("the first horizon in the ledger", lambda: horizons_in(ledger) >= 1, 120)
        time.sleep(1.0)  # the first horizon's winner drives
        relay.down()
        time.sleep(OUTAGE_S)
        relay.up()
        record = finished(proc, tmp_path / "tank.json", 300)
    finally:
        relay.close()
        stop(proc, cloud_proc, plant_proc)
    active, unread = record["active"], record["unread"]
    y, u = np.array(record["y"], dtype=float), np.array(record["u"], dtype=float)
    assert len(active) == scenario.n_samples
    assert unread and Ne <= unread[0] < 2 * Ne, unread
    gone, back = unread[0], unread[-1] + 1
    assert back - gone >= 0.8 * OUTAGE_S / 0.1  # the plant was away about as long as cut
    events = [(k, kind, d) for k, kind, _, d in record["events"]]
    assert not any("actuator" in d for _, _, d in events), events  # a held move is no fault
    assert any(k == gone and kind == "site-fault" and "the plant cannot be read" in d
               for k, kind, d in events), events
    # the local PI from the outage to the horizon's end, then the selector's vendor again
    assert active[gone - 1] != LOCAL_PI_NAME
    assert set(active[gone:2 * Ne]) == {LOCAL_PI_NAME}
    assert active[2 * Ne] != LOCAL_PI_NAME
    # nothing written while the plant was away: the move held, and none past the rate limits
    assert np.all(u[gone:back] == u[gone - 1])
    assert np.all(np.abs(np.diff(u, axis=0)) <= m.du_max + 1e-9)
    # the recovery makes no excursion of its own: from the first checked reading back, the
    # plant's weighted error (the platform's index, W_e) stays within what the outage itself
    # left; the local PI corrects the density the outage let drift, and the level moves with
    # it as the coupled process does (the finding's recovery moved it 2.8 m3 on a stale
    # estimate: 0.0078 in this index, against the 0.002 an outage like this leaves)
    r = scenario.setpoint_samples()
    first = next(k for k in range(back, len(active)) if np.all(np.isfinite(y[k])))
    assert first <= back + 2  # two fresh readings, and the site acts on them
    index = ((y[first:2 * Ne] - r[first:2 * Ne]) ** 2) @ np.asarray(scenario.W_e)
    assert index.max() <= 1.05 * index[0] + 1e-6, (index[0], index.max(), int(index.argmax()))
