"""Admission by conformance, as a site runs it: ``compete`` runs the kit's hard checks on each
vendor version the first time it competes, records the outcome in the ledger, refuses a vendor
that fails one, and does not check a version that passed again."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from fixture_dists import build_wheels, store_path

from cloudapc.ledger import Ledger
from cloudapc.market.store import install
from cloudapc.market.trust import TrustStore

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "tests" / "data" / "short.toml"

JUMPY = '''
from cloudapc.protocol import Controller, ControllerInfo, hookimpl


class Jumpy(Controller):
    """Jumps straight to the top of every input's range: ignores the rate limits."""

    info = ControllerInfo(name="jumpy", version="0.1.0", vendor="Jumpy Ltd", bandwidth=100.0)

    def init(self, spec):
        self.top = [s.max for s in spec.inputs]

    def shadow_step(self, obs):
        return self.top

    def step(self, obs):
        return self.top


@hookimpl
def cloudapc_controller():
    return Jumpy()
'''

PYPROJECT = '''
[build-system]
requires = ["setuptools>=70.1"]
build-backend = "setuptools.build_meta"

[project]
name = "cloudapc-vendor-jumpy"
version = "0.1.0"
dependencies = ["cloudapc"]

[project.entry-points."cloudapc.controllers"]
jumpy = "cloudapc_vendor_jumpy"

[tool.setuptools.packages.find]
where = ["src"]
'''


def _cli(*args: object, env: dict[str, str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cloudapc.cli", *map(str, args)], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=600)


def test_compete_checks_new_versions_refuses_failures_and_remembers_passes(
        tmp_path: Path) -> None:
    jumpy = tmp_path / "jumpy"
    (jumpy / "src" / "cloudapc_vendor_jumpy").mkdir(parents=True)
    (jumpy / "pyproject.toml").write_text(PYPROJECT)
    (jumpy / "src" / "cloudapc_vendor_jumpy" / "__init__.py").write_text(JUMPY)
    steady = tmp_path / "steady"
    env = {**os.environ, "COLUMNS": "300"}
    made = _cli("new-vendor", "steady", "--dir", steady, env=env, cwd=tmp_path)
    assert made.returncode == 0, made.stderr
    store = tmp_path / "store"  # as a site installs them (unsigned, in development)
    trust = TrustStore.load(tmp_path / "trust")
    for wheel in build_wheels([jumpy, steady], tmp_path / "wheels", tmp_path):
        install(str(wheel), trust, allow_unsigned=True, root=store)
    env["CLOUDAPC_STORE"] = store_path(store)
    ledger = tmp_path / "ledger.db"

    def compete(report: Path) -> tuple[subprocess.CompletedProcess[str], dict]:  # type: ignore[type-arg]
        done = _cli("compete", "--scenario", SHORT, "--no-alone", "--allow-unsigned",
                    "--controllers", "jumpy,steady", "--ledger", ledger, "--json", report,
                    env=env, cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        return done, json.loads(report.read_text())

    first, report = compete(tmp_path / "1.json")
    assert "admission: running the conformance kit's hard checks on jumpy, steady" in " ".join(
        first.stderr.split())
    assert report["controllers"] == ["local-pi", "steady"]
    why = report["refused"]["jumpy"]
    assert why.startswith("failed the conformance kit: bounds:") and "rate limit" in why
    assert "cloudapc-conformance jumpy" in why
    assert "not run: jumpy: failed the conformance kit" in " ".join(first.stdout.split())
    assert report["conformance"]["steady"].startswith("checked now")

    with Ledger(ledger, readonly=True) as led:
        rows = {r["name"]: r for r in led.rows("SELECT * FROM conformance ORDER BY seq")}
        assert rows["steady"]["passed"] == 1 and json.loads(rows["steady"]["failed"]) == []
        assert rows["jumpy"]["passed"] == 0
        failed = {f["check"] for f in json.loads(rows["jumpy"]["failed"])}
        assert {"bounds", "bumpless", "unreachable", "constraints"} <= failed
        assert (rows["jumpy"]["distribution"], rows["jumpy"]["version"]) == (
            "cloudapc-vendor-jumpy", "0.1.0")
        vendors = {v["name"]: v for v in led.rows("SELECT * FROM vendors")}
        assert vendors["jumpy"]["admitted"] == 0
        assert vendors["jumpy"]["refused_reason"].startswith("failed the conformance kit")
        assert led.verify()[0].ok

    # unsigned versions can change under the same number: both are checked again
    second, report = compete(tmp_path / "2.json")
    assert "hard checks on jumpy, steady" in " ".join(second.stderr.split())
    assert "jumpy" in report["refused"]


def test_a_signed_version_that_passed_is_not_checked_again(tmp_path: Path) -> None:
    env = {**os.environ, "COLUMNS": "300"}
    ledger = tmp_path / "l.db"
    runs = []
    for i in range(2):
        report = tmp_path / f"{i}.json"
        done = _cli("compete", "--scenario", SHORT, "--no-alone", "--controllers", "inverse",
                    "--ledger", ledger, "--json", report, env=env, cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        runs.append((done, json.loads(report.read_text())))
    (first, r1), (second, r2) = runs
    assert "hard checks on inverse" in first.stderr
    assert r1["conformance"]["inverse"].startswith("checked now")
    assert "admission" not in second.stderr
    assert r2["conformance"]["inverse"].startswith("passed the hard checks on ")
    with Ledger(ledger, readonly=True) as led:
        rows = led.rows("SELECT name, passed, key_id FROM conformance")
    assert [(r["name"], r["passed"]) for r in rows] == [("inverse", 1)] and rows[0]["key_id"]


def test_skip_conformance_admits_without_checks_and_says_so(tmp_path: Path) -> None:
    env = {**os.environ, "COLUMNS": "300"}
    report = tmp_path / "r.json"
    done = _cli("compete", "--scenario", SHORT, "--no-alone", "--controllers", "inverse",
                "--skip-conformance", "--ledger", tmp_path / "l.db", "--json", report,
                env=env, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "NOT CHECKED (--skip-conformance)" in done.stdout
    assert "admission" not in done.stderr
    assert json.loads(report.read_text())["conformance"] == {}
