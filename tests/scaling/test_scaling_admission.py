"""Admission on a site that scales what vendors see: the conformance kit runs in scaled units
too (the vendor never meets the physical spec), and a scaled pass is remembered apart from a
physical one."""

from __future__ import annotations

import json
from pathlib import Path

from cloudapc.conformance.admission import admit
from cloudapc.conformance.harness import Harness, Target
from cloudapc.conformance.kit import KIT_VERSION
from cloudapc.ledger import Ledger
from cloudapc.market import find_plugin
from cloudapc.market.scaling import ScaledSandboxSession
from cloudapc.market.trust import Admission, TrustStore
from cloudapc.model import get_plant
from cloudapc.scenarios import load_scenario


def test_the_kit_hands_a_scaled_spec_to_the_plugin() -> None:
    plugin = find_plugin("inverse")
    h = Harness(Target("inverse", plugin), get_plant("surge-tank"), scaled=True)
    try:
        s = h.session()
        assert isinstance(s, ScaledSandboxSession)
        seen = s.scaling.vendor_spec(h.spec)
        assert all((sig.min, sig.max) == (0.0, 1.0) for sig in (*seen.inputs, *seen.outputs))
        assert seen.parameters == ()
    finally:
        h.close()


def test_admission_checks_in_scaled_units_and_remembers_it_apart(tmp_path: Path) -> None:
    plugin = find_plugin("inverse")
    admission = Admission(TrustStore.load())
    verdict = admission.check(plugin)
    assert verdict.ok and verdict.key_id
    deadline = load_scenario().deadline_s
    key = (plugin.distribution, plugin.version, verdict.key_id, "surge-tank", KIT_VERSION,
           deadline)
    with Ledger(tmp_path / "l.db") as ledger:
        ledger.record_conformance({  # a pass in physical units, with figures
            "name": "inverse", "distribution": plugin.distribution, "version": plugin.version,
            "key_id": verdict.key_id, "plant": "surge-tank", "kit_version": KIT_VERSION,
            "deadline_s": deadline, "passed": True, "failed": "[]", "counts": "{}",
            "seconds": 1.0, "scaled": 0,
            "loops": json.dumps([{"output": "v", "settling": 0.07, "bandwidth": 50.0}])})
        assert ledger.conformance_passed(*key) is not None
        assert ledger.conformance_passed(*key, scaled=True) is None  # says nothing of scaled
        heard: list[list[str]] = []
        (outcome,) = admit({"inverse": plugin}, {"inverse": verdict}, "surge-tank", ledger,
                           admission, heard.append, deadline, scaled=True).values()
        assert heard == [["inverse"]] and outcome.passed, outcome.detail
        assert [lp.output for lp in outcome.loops] == ["v", "rho"]
        last = ledger.rows("SELECT scaled, passed FROM conformance ORDER BY seq DESC LIMIT 1")
        assert last == [{"scaled": 1, "passed": 1}]
        assert ledger.conformance_passed(*key, scaled=True) is not None
        assert ledger.verify()[0].ok
