"""Without bubblewrap (issue 3, item 3): the run goes on with rlimits alone and the platform says
so loudly, once; ``require_isolation = true`` refuses to run any vendor instead.

bwrap is hidden by running the CLI with a PATH that lacks it (sandbox.isolation.bwrap() looks it
up with shutil.which).
"""

from __future__ import annotations

import math
import os
import resource
import shutil
import sys
from pathlib import Path

import pytest
from sandbox_support import N_HORIZONS, SECRET_VAR, SHORT, Accepting, Fixtures, compete

WARNING = "WARNING: bubblewrap (bwrap) is not usable here"
NO_BWRAP_PATH = f"/usr/local/bin:/nonexistent:{Path(sys.executable).parent}"
MB = 1 << 20


@pytest.fixture(scope="module")
def no_bwrap_path() -> str:
    if shutil.which("bwrap", path=NO_BWRAP_PATH) is not None:
        pytest.skip(f"bwrap is on {NO_BWRAP_PATH}: cannot hide it")
    return NO_BWRAP_PATH


def test_without_bwrap_the_run_goes_on_with_rlimits_and_one_warning(
    fixtures: Fixtures, tmp_path: Path, no_bwrap_path: str
) -> None:
    # two sandboxed vendors: the warning still comes once
    run = compete(fixtures, ["tame", "hostile_nan"], tmp_path, path=no_bwrap_path)
    assert run.rc == 0, run.explain()
    assert run.stderr.count(WARNING) == 1, run.stderr[-3000:]
    assert WARNING not in run.stdout
    report = run.report
    assert report is not None
    assert len(report["horizons"]) == N_HORIZONS
    assert report["hosting"] == {"local-pi": "site", "tame": "sandboxed",
                                 "hostile_nan": "sandboxed"}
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


def test_require_isolation_refuses_without_bwrap(
    fixtures: Fixtures, tmp_path: Path, no_bwrap_path: str
) -> None:
    scenario = tmp_path / "strict.toml"
    scenario.write_text(SHORT.read_text(encoding="utf-8") + "\n[site]\nrequire_isolation = true\n",
                        encoding="utf-8")
    run = compete(fixtures, ["tame"], tmp_path, scenario=scenario, path=no_bwrap_path)
    assert run.rc == 2, run.explain()
    lines = [line for line in run.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, run.stderr
    assert lines[0].startswith("cloudapc-market: error: ")
    assert "'tame'" in lines[0] and "require_isolation" in lines[0]
    assert "Traceback" not in run.stderr and WARNING not in run.stderr
    assert run.report is None  # nothing ran, so no report
    assert run.logs == {}      # and no sandbox was started


def test_without_bwrap_a_vendor_reaches_the_network_as_warned(
    fixtures: Fixtures, tmp_path: Path, no_bwrap_path: str
) -> None:
    """The control for the network test: with rlimits alone the same fixture does connect (as
    the warning says), so the listener there would have seen a connection got through."""
    with Accepting(fixtures.listener) as listening:
        run = compete(fixtures, ["hostile_net"], tmp_path, path=no_bwrap_path)
    assert run.rc == 0, run.explain()
    assert run.stderr.count(WARNING) == 1
    assert run.report is not None and run.report["verdicts"] == []
    assert "NET-CONNECTED import 127.0.0.1" in run.log("hostile_net").decode()
    assert len(listening.accepted) >= 4  # import, init, shadow_step and step, at least
