"""The default ``compete`` gives the same figures with every vendor sandboxed as in process
(issue 3, "What must hold"): the platform's and every controller-alone index, to 1e-9 relative.

Runs the installed reference vendors only: the site's store, no fixture plugin.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from sandbox_support import ROOT, RUN_TIMEOUT_S

REL = 1e-9


def _compete(json_path: Path, *extra: str) -> dict[str, Any]:
    # the figures, not admission, are under test (the tick budget is CPU time: a loaded machine
    # times no vendor out)
    scenario = ROOT / "tests" / "data" / "short.toml"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    args = [sys.executable, "-m", "cloudapc.cli", "compete", "--scenario",
            str(scenario), "--json", str(json_path), "--skip-conformance", *extra]
    done = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S, stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(json_path.read_text(encoding="utf-8"))


def test_default_compete_same_figures_sandboxed_and_in_process(tmp_path: Path) -> None:
    boxed = _compete(tmp_path / "a.json")
    local = _compete(tmp_path / "b.json", "--in-process")
    vendors = [n for n in boxed["controllers"] if n != "local-pi"]
    if not vendors:
        pytest.skip("no vendor plugin is installed")
    assert boxed["controllers"] == local["controllers"]
    assert {boxed["hosting"][n] for n in vendors} == {"sandboxed"}
    assert {local["hosting"][n] for n in vendors} == {"in-process"}
    assert boxed["debug_in_process"] is False and local["debug_in_process"] is True
    assert boxed["verdicts"] == [] and local["verdicts"] == []
    assert boxed["platform"]["sse_total"] == pytest.approx(local["platform"]["sse_total"],
                                                           rel=REL, abs=0)
    assert boxed["platform"]["selected"] == local["platform"]["selected"]
    assert sorted(boxed["alone"]) == sorted(local["alone"]) == sorted(boxed["controllers"])
    for name in boxed["alone"]:
        assert boxed["alone"][name]["sse_total"] == pytest.approx(
            local["alone"][name]["sse_total"], rel=REL, abs=0), name
