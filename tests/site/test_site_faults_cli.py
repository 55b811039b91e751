"""A fault as an operator meets it: ``cloudapc-market compete`` on a scenario with a sensor fault,
sandboxed vendors, a real ledger file: the terminal, the JSON report and the ledger all tell it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from fault_support import BASE, fault

from cloudapc.ledger import Ledger

SCENARIO = BASE.replace('name = "faults"', 'name = "rho-sensor-fails"\n'
                       'description = "the density sensor reads NaN for 0.05 h"') + fault(
    "sensor-nan", "rho", 0.6, 0.65)


def test_compete_reports_and_records_a_sensor_fault(tmp_path: Path) -> None:
    sc, report, ledger = tmp_path / "fault.toml", tmp_path / "r.json", tmp_path / "l.db"
    sc.write_text(SCENARIO)
    p = subprocess.run([sys.executable, "-m", "cloudapc.cli", "compete", "--scenario", str(sc),
                        "--no-alone", "--skip-conformance", "--json", str(report),
                        "--ledger", str(ledger)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    out = " ".join(p.stdout.split())
    assert "site-fault at t = 0.600: non-finite on rho" in out
    assert "local PI in control after a fallback: 0.600-1.000 h" in out
    data = json.loads(report.read_text())
    assert data["fallback"] == [[0.6, 1.0]]
    assert data["alone"] == {}
    assert data["platform"]["site_faults"] == 2  # the NaN, and the move held past 10 samples
    assert data["disturbance"] == "measured"
    kinds = [e["kind"] for e in data["events"]]
    assert {"site-fault", "fallback", "fault-cleared", "handover"} <= set(kinds)
    fb = next(e for e in data["events"] if e["kind"] == "fallback")
    assert fb["k"] == 300 and fb["controller"] == "local-pi" and "rho" in fb["detail"]
    assert data["horizons"][1]["active"] == "local-pi"  # it ran most of 0.5-1.0
    assert data["horizons"][2]["active"] != "local-pi"  # given back at 1.0
    with Ledger(ledger, readonly=True) as led:
        rows = led.rows("SELECT kind, controller, detail, while_active FROM events "
                        "WHERE kind IN ('site-fault', 'fault-cleared', 'fallback') ORDER BY seq")
        assert [r["kind"] for r in rows] == ["site-fault", "fallback", "site-fault",
                                             "fault-cleared", "fault-cleared"]
        assert rows[0]["detail"].startswith("non-finite on rho")
        assert "the last checked move is held" in rows[2]["detail"]
        assert "the local PI starts again from them" in rows[4]["detail"]
        verification, missing = led.verify()
        assert verification.ok and not missing
        # the vendor that was driving is not blamed for the site's fault
        assert all(h.incidents == 0 for h in led.histories().values())
