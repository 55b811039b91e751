"""Without bubblewrap (issue 12): isolation fails closed. Nothing vendor-supplied runs (not
``compete``, not ``--predict``, not the conformance kit, not admission) unless the development
flag ``--allow-unisolated`` is given; then the run goes on with rlimits and the sandbox's cgroups,
marked on the terminal, in the JSON report and in the ledger. ``require_isolation = true``
refuses the flag.

bwrap is hidden by running the CLI with a PATH that lacks it (sandbox.isolation.bwrap() looks it
up with shutil.which).
"""

from __future__ import annotations

import json
import math
import os
import resource
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
from fixture_dists import store_path
from sandbox_support import N_HORIZONS, ROOT, SECRET_VAR, SHORT, Accepting, Fixtures, compete

WARNING = "UNISOLATED (--allow-unisolated, development only)"
REFUSAL = ("bubblewrap (bwrap) cannot run here, so no vendor plugin is run: install it "
           "(`apt-get install bubblewrap`), or pass --allow-unisolated (development only)")
NO_BWRAP_PATH = f"/usr/local/bin:/nonexistent:{Path(sys.executable).parent}"
MB = 1 << 20
FLAG = ["--allow-unisolated"]


def one_line_error(stderr: str, prog: str = "cloudapc-market") -> str:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, stderr
    assert lines[0].startswith(f"{prog}: error: ") and "Traceback" not in stderr
    return lines[0]


@pytest.fixture(scope="module")
def no_bwrap_path() -> str:
    if shutil.which("bwrap", path=NO_BWRAP_PATH) is not None:
        pytest.skip(f"bwrap is on {NO_BWRAP_PATH}: cannot hide it")
    return NO_BWRAP_PATH


def test_without_bwrap_the_run_goes_on_with_rlimits_and_one_warning(
    fixtures: Fixtures, tmp_path: Path, no_bwrap_path: str
) -> None:
    # two sandboxed vendors: the warning still comes once, at the start
    ledger = tmp_path / "ledger.db"
    run = compete(fixtures, ["tame", "hostile_nan"], tmp_path, path=no_bwrap_path,
                  extra=[*FLAG, "--ledger", str(ledger)])
    assert run.rc == 0, run.explain()
    assert run.stderr.count(WARNING) == 1, run.stderr[-3000:]
    assert "(DEVELOPMENT, --allow-unisolated: no bubblewrap)" in run.stdout
    report = run.report
    assert report is not None
    assert len(report["horizons"]) == N_HORIZONS
    assert report["hosting"] == {"local-pi": "site", "tame": "unisolated",
                                 "hostile_nan": "unisolated"}
    assert report["isolation"]["namespaces"] is False
    assert report["isolation"]["allow_unisolated"] is True
    with sqlite3.connect(ledger) as db:  # and in the ledger, the run's and each vendor's row
        hosting = dict(db.execute("SELECT name, hosting FROM vendors").fetchall())
        (settings,) = db.execute("SELECT settings FROM runs").fetchone()
    assert hosting == {"local-pi": "site", "tame": "unisolated", "hostile_nan": "unisolated"}
    assert json.loads(settings)["isolation"]["hosting"] == "unisolated"
    assert report["platform"]["violations"] == 0
    assert all(math.isfinite(v) and v <= 100.0 + 1e-9
               for v in report["platform"]["max_move"].values())
    # tame wins the first horizon (the tie with hostile_nan goes to the first named) and never
    # misbehaves: nobody faults
    assert report["horizons"][0]["winner"] == "tame"
    assert report["verdicts"] == []
    # what the vendor saw: the rlimits, no user namespace (root stays root), a cleared
    # environment all the same
    text = run.log("tame").decode()
    limits = dict(kv.split("=") for kv in
                  next(line for line in text.splitlines()
                       if line.startswith("TAME-LIMITS ")).split()[1:])

    def capped(value: int, what: int) -> int:
        hard = resource.getrlimit(what)[1]
        return value if hard == resource.RLIM_INFINITY else min(value, hard)

    assert int(limits["AS"]) == capped(4096 * MB, resource.RLIMIT_AS)
    assert int(limits["CPU"]) == capped(900, resource.RLIMIT_CPU)
    assert int(limits["FSIZE"]) == capped(16 * MB, resource.RLIMIT_FSIZE)
    assert int(limits["NOFILE"]) == capped(64, resource.RLIMIT_NOFILE)
    assert int(limits["NPROC"]) == capped(64, resource.RLIMIT_NPROC)
    assert int(limits["CORE"]) == 0
    uid = next(line for line in text.splitlines() if line.startswith("TAME-UID "))
    assert uid.split()[1] == str(os.getuid())  # not mapped: no user namespace
    env = next(line for line in text.splitlines() if line.startswith("TAME-ENV ")).split()[1:]
    assert SECRET_VAR not in env
    assert fixtures.secret.encode() not in run.everything()


def test_without_bwrap_and_without_the_flag_nothing_runs(
    fixtures: Fixtures, tmp_path: Path, no_bwrap_path: str
) -> None:
    """compete refuses in one line that says what to do, before any vendor code runs: no
    sandbox started (no log), no report, nothing in the ledger."""
    ledger = tmp_path / "ledger.db"
    run = compete(fixtures, ["tame"], tmp_path, path=no_bwrap_path,
                  extra=["--ledger", str(ledger)])
    assert run.rc == 2, run.explain()
    assert one_line_error(run.stderr) == f"cloudapc-market: error: {REFUSAL}"
    assert run.report is None and run.logs == {}
    assert not ledger.exists()


def test_without_bwrap_admission_runs_no_kit(
    fixtures: Fixtures, tmp_path: Path, no_bwrap_path: str
) -> None:
    """The same refusal where the first compete would run the conformance kit on a vendor: the
    kit never starts it (a refusal recorded as the vendor's failure would blame the vendor)."""
    env = dict(os.environ, PATH=no_bwrap_path, CLOUDAPC_STORE=store_path(fixtures.target))
    ledger = tmp_path / "ledger.db"
    done = subprocess.run([sys.executable, "-m", "cloudapc.cli", "compete", "--scenario",
                           str(SHORT), "--controllers", "lmpc", "--no-alone", "--ledger",
                           str(ledger), "--log-dir", str(tmp_path / "logs")],
                          env=env, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 2
    assert one_line_error(done.stderr) == f"cloudapc-market: error: {REFUSAL}"
    assert not ledger.exists() and not list((tmp_path / "logs").glob("*.log"))


def test_without_bwrap_predict_and_the_kit_refuse(
    fixtures: Fixtures, tmp_path: Path, no_bwrap_path: str
) -> None:
    env = dict(os.environ, PATH=no_bwrap_path, CLOUDAPC_STORE=store_path(fixtures.target))
    trace = ROOT / "tests" / "predict" / "data" / "short_trace.toml"
    predict = subprocess.run([sys.executable, "-m", "cloudapc.cli", "compete", "--predict",
                              str(trace), "--controllers", "tame", "--allow-unsigned",
                              "--skip-conformance", "--no-ledger"],
                             env=env, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert predict.returncode == 2
    assert one_line_error(predict.stderr) == f"cloudapc-market: error: {REFUSAL}"
    kit = [sys.executable, "-m", "cloudapc.conformance.cli", "tame", "--checks", "metadata",
           "--json"]
    refused = subprocess.run(kit, env=env, capture_output=True, text=True, timeout=120,
                             cwd=tmp_path)
    assert refused.returncode == 2
    assert one_line_error(refused.stderr, "cloudapc-conformance") == (
        f"cloudapc-conformance: error: {REFUSAL}")
    allowed = subprocess.run([*kit, *FLAG], env=env, capture_output=True, text=True,
                             timeout=120, cwd=tmp_path)
    got = json.loads(allowed.stdout)  # it ran (tame declares no bandwidth: metadata fails)
    assert allowed.returncode == 1, allowed.stderr
    assert [(r["check"], r["status"]) for r in got["results"]] == [("metadata", "failed")]
    assert got["isolation"]["hosting"] == "unisolated"


def test_require_isolation_refuses_the_flag(
    fixtures: Fixtures, tmp_path: Path, no_bwrap_path: str
) -> None:
    scenario = tmp_path / "strict.toml"
    scenario.write_text(SHORT.read_text(encoding="utf-8") + "\n[site]\nrequire_isolation = true\n",
                        encoding="utf-8")
    run = compete(fixtures, ["tame"], tmp_path, scenario=scenario, path=no_bwrap_path,
                  extra=FLAG)
    assert run.rc == 2, run.explain()
    line = one_line_error(run.stderr)
    assert "require_isolation" in line and "--allow-unisolated" in line
    assert WARNING not in run.stderr
    assert run.report is None  # nothing ran, so no report
    assert run.logs == {}      # and no sandbox was started


def test_without_bwrap_a_vendor_reaches_the_network_as_warned(
    fixtures: Fixtures, tmp_path: Path, no_bwrap_path: str
) -> None:
    """The control for the network test: with rlimits alone the same fixture does connect (as
    the warning says), so the listener there would have seen a connection got through."""
    with Accepting(fixtures.listener) as listening:
        run = compete(fixtures, ["hostile_net"], tmp_path, path=no_bwrap_path, extra=FLAG)
    assert run.rc == 0, run.explain()
    assert run.stderr.count(WARNING) == 1
    assert run.report is not None and run.report["verdicts"] == []
    assert "NET-CONNECTED import 127.0.0.1" in run.log("hostile_net").decode()
    assert len(listening.accepted) >= 4  # import, init, shadow_step and step, at least
