"""Where the machine lets the platform make no cgroup (issue 12): the run says so at the start,
falls back to per-process rlimits and a wall-clock tick budget, and is marked like an unisolated
run, on the terminal, in the JSON report and on every vendor."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cloudapc import cli
from cloudapc.market import isolation, sandbox_process
from sandbox.cgroups import Plan

SHORT = Path(__file__).resolve().parents[1] / "data" / "short.toml"


def test_without_cgroups_the_run_is_marked_and_the_budget_is_the_wall_clock(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    for where in (sandbox_process, isolation):  # the sandboxes' cgroups, what a run is told
        monkeypatch.setattr(where, "machine_plan", lambda: Plan("", {}))
    report = tmp_path / "r.json"
    rc = cli.main(["compete", "--scenario", str(SHORT), "--controllers", "lmpc", "--no-alone",
                   "--skip-conformance", "--no-ledger", "--json", str(report)])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert err.count("NO CGROUP: the machine lets the platform make no cgroup") == 1
    assert "(no cgroup: wall-clock budget, rlimits only)" in out
    got = json.loads(report.read_text())
    assert got["hosting"] == {"local-pi": "site", "lmpc": "rlimits-only"}
    assert got["isolation"] == {"hosting": "rlimits-only", "namespaces": True, "cgroup": None,
                                "missing": ["cpu-time", "cpu-weight", "memory", "pids"],
                                "budget": "wall-clock", "allow_unisolated": False}
