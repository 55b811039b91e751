"""``compete`` runs only verified plugins: an unsigned one is listed as not run unless
``--allow-unsigned``, and then it is marked unsigned on the terminal and in the report. (The
fixture plugins are not built to pass the conformance kit: ``--skip-conformance``; admission by
conformance is tested in tests/market/test_market_admission.py.)"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from fixture_dists import store_path
from sandbox_support import SHORT, Fixtures


def _compete(fx: Fixtures, tmp: Path, *extra: str) -> tuple[subprocess.CompletedProcess[str],
                                                             dict]:  # type: ignore[type-arg]
    report = tmp / "r.json"
    env = {**os.environ, "CLOUDAPC_STORE": store_path(fx.target), "COLUMNS": "200"}
    done = subprocess.run([sys.executable, "-m", "cloudapc.cli", "compete", "--scenario",
                           str(SHORT), "--no-alone", "--controllers", "tame,inverse", "--json",
                           str(report), "--skip-conformance", *extra], cwd=tmp, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return done, json.loads(report.read_text())


def test_unsigned_plugin_is_not_run_by_default(fixtures: Fixtures, tmp_path: Path) -> None:
    done, report = _compete(fixtures, tmp_path)
    assert "not run: tame: unsigned" in done.stdout
    assert report["refused"] == {"tame": report["refused"]["tame"]}
    assert report["refused"]["tame"].startswith("unsigned: no cloudapc-manifest.json")
    assert report["controllers"] == ["local-pi", "inverse"]
    assert report["signatures"]["inverse"]["status"] == "verified"


def test_allow_unsigned_runs_it_marked(fixtures: Fixtures, tmp_path: Path) -> None:
    done, report = _compete(fixtures, tmp_path, "--allow-unsigned")
    assert "UNSIGNED (--allow-unsigned): tame" in done.stdout
    assert report["refused"] == {}
    assert report["controllers"] == ["local-pi", "tame", "inverse"]
    assert report["signatures"]["tame"]["status"] == "unsigned"
    assert report["signatures"]["inverse"]["status"] == "verified"


def test_a_plugin_that_cannot_start_does_not_stop_the_others(fixtures: Fixtures,
                                                             tmp_path: Path) -> None:
    report = tmp_path / "r.json"
    env = {**os.environ, "CLOUDAPC_STORE": store_path(fixtures.target), "COLUMNS": "200"}
    done = subprocess.run([sys.executable, "-m", "cloudapc.cli", "compete", "--scenario",
                           str(SHORT), "--controllers", "hostile_import,tame,inverse",
                           "--allow-unsigned", "--skip-conformance", "--json", str(report)],
                          cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    result = json.loads(report.read_text())
    assert result["controllers"] == ["local-pi", "tame", "inverse"]
    assert result["refused"]["hostile_import"].startswith("failed to start")
    assert set(result["alone"]) == {"local-pi", "tame", "inverse"}
    assert "not run: hostile_import: failed to start" in done.stdout
