"""Hostile plugins (issue 3, item 7): each attack achieves nothing, and the competition finishes
with every horizon recorded and the plant on a valid controller.

Every fixture controls well until it holds the plant (the handover at k = 250), then attacks in
``step``; the attacks on the machine (network, files, secrets) start at import already. Each test
runs ``compete --no-alone --controllers <fixture>`` on the 1 h scenario in a subprocess.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from fixture_dists import store_path
from sandbox_support import (
    ATTACK_K,
    HERE,
    LMPC_IN_TREE,
    LOCAL,
    ROOT,
    SHORT,
    Accepting,
    Fixtures,
    Run,
    cgroups_left,
    check_finished,
    check_unharmed,
    compete,
    wait_gone,
)

from cloudapc.market.sandboxed import LOG_CAP
from sandbox.cgroups import machine_plan

TRUNCATED = b"\n[cloudapc: log truncated]\n"
#: how often each attack of the write and read fixtures runs: once at import, init and the
#: first shadow step; in ``step`` twice, live and in the oracle's copy of the horizon it holds
#: the plant in (forked at k = 250, before the attack; docs/oracle.md), contained both times
ATTACKS = {"import": 1, "init": 1, "shadow": 1, "step": 2}

#: fixture, verdicts the platform may give, the sample of the fault
MISBEHAVING = [
    pytest.param("hostile_spin", {"timeout"}, ATTACK_K, id="spin"),
    pytest.param("hostile_sleep", {"timeout"}, ATTACK_K, id="sleep"),
    pytest.param("hostile_segv", {"crash"}, ATTACK_K, id="segfault"),
    pytest.param("hostile_exit", {"crash"}, 300, id="exit"),
    # the kernel decides which comes first: a refused fork/allocation, or the deadline
    pytest.param("hostile_fork", {"crash", "timeout"}, ATTACK_K, id="fork-bomb"),
    pytest.param("hostile_alloc", {"crash", "timeout"}, ATTACK_K, id="alloc"),
    pytest.param("hostile_nan", {"non-finite"}, ATTACK_K, id="nan"),
    # "protocol" is the verdict the issue names; the host's slowness makes it "timeout" (see
    # test_oversized_answer_gets_a_protocol_verdict): contained either way
    pytest.param("hostile_huge", {"protocol", "timeout"}, ATTACK_K, id="100MB-answer"),
]


@dataclass
class Observed:
    """A run and the machine's state around it."""

    run: Run
    left_behind: list[int]
    cgroups_after: list[Path]


@pytest.fixture(scope="session")
def hostile_run(
    fixtures: Fixtures, tmp_path_factory: pytest.TempPathFactory
) -> Callable[[str], Observed]:
    """``compete`` with one fixture, once per session however many tests look at it."""
    done: dict[str, Observed] = {}

    def get(name: str) -> Observed:
        if name not in done:
            run = compete(fixtures, [name], tmp_path_factory.mktemp(name))
            done[name] = Observed(run, wait_gone(name), cgroups_left(run))
        return done[name]

    return get


@pytest.mark.parametrize(("name", "verdicts", "fault_k"), MISBEHAVING)
def test_misbehaving_plugin_is_contained(
    fixtures: Fixtures, hostile_run: Callable[[str], Observed], name: str, verdicts: set[str],
    fault_k: int,
) -> None:
    seen = hostile_run(name)
    run = seen.run
    report = check_finished(run, name, fixtures)
    mine = run.verdicts(name)
    assert len(mine) == 1, mine  # excluded for the rest of the horizon: one fault only
    fault = mine[0]
    print(f"{name}: verdict {fault['verdict']} at k = {fault['k']}: {fault['detail'][:160]}")
    assert fault["verdict"] in verdicts, fault
    assert fault["k"] == fault_k
    # the local PI has the plant within the same sample, and keeps it to the end
    assert [e["k"] for e in run.events("fallback", LOCAL)] == [fault_k]
    assert report["horizons"][1]["active"] == LOCAL
    assert run.events("restart") == []  # the fault is in the last horizon: nothing to restart
    # no process of the sandbox is left behind (a fork bomb's children included), nor its
    # cgroups (a machine-wide process count would also count the tests beside this one)
    assert seen.left_behind == []
    assert seen.cgroups_after == []


@pytest.mark.parametrize("name", ["hostile_spin", "hostile_fork"])
def test_killed_sandbox_leaves_no_cgroup(hostile_run: Callable[[str], Observed],
                                         name: str) -> None:
    if not machine_plan().version:
        pytest.skip("the platform can make no cgroup here")
    seen = hostile_run(name)
    assert seen.run.rc == 0
    assert seen.cgroups_after == []


def test_oversized_answer_gets_a_protocol_verdict(
    fixtures: Fixtures, tmp_path: Path
) -> None:
    """Building and dropping 13 million floats takes the vendor ~80 ms, past the default 72 ms
    deadline (a timeout, which the contained-plugin test accepts). With time to spare, the host
    refuses the answer unconverted: a protocol verdict, not a 78 MB frame."""
    scenario = tmp_path / "patient.toml"
    scenario.write_text(SHORT.read_text() + "\n[site]\ndeadline_ms = 2000\n")
    run = compete(fixtures, ["hostile_huge"], tmp_path, scenario=scenario)
    assert run.rc == 0, run.stderr
    verdicts = run.verdicts("hostile_huge")
    assert [v["verdict"] for v in verdicts] == ["protocol"], verdicts
    assert "13000000 values" in verdicts[0]["detail"]


# -- time to verdict: the platform never waits past the deadline for a hostile sandbox ----------
@pytest.fixture(scope="session")
def probed(fixtures: Fixtures) -> dict[str, dict[str, Any]]:
    names = [p.values[0] for p in MISBEHAVING]
    env = dict(os.environ, CLOUDAPC_STORE=store_path(fixtures.target))
    done = subprocess.run([sys.executable, str(HERE / "verdict_probe.py"), str(SHORT), *names],
                          env=env, capture_output=True, text=True, timeout=300,
                          cwd=fixtures.work)
    assert done.returncode == 0, done.stderr[-3000:]
    results = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    return {r["name"]: r for r in results}


@pytest.mark.parametrize(("name", "verdicts", "fault_k"), MISBEHAVING)
def test_time_to_verdict(
    probed: dict[str, dict[str, Any]], name: str, verdicts: set[str], fault_k: int
) -> None:
    got = probed[name]
    print(f"{name}: {got['verdict']} at k = {got['k']} after {1e3 * got['seconds']:.1f} ms "
          f"(deadline {1e3 * got['deadline_s']:.0f} ms; slowest good tick "
          f"{1e3 * got['worst_good_tick_s']:.1f} ms): {got['detail'][:120]}")
    assert got["verdict"] in verdicts
    assert got["k"] == fault_k
    # within the tick: a sandbox that spins spends its CPU budget in about that much wall
    # clock; one that sleeps meets the wall-clock backstop; plus the time to kill it
    limit = got["backstop_s"] if name == "hostile_sleep" else got["deadline_s"]
    assert got["seconds"] <= limit + 0.5
    if got["worst_good_cpu_s"] is not None:  # the kernel's count: no load can change it
        assert got["worst_good_cpu_s"] < got["deadline_s"]


# -- attacks that must achieve nothing, and leave the plugin in control -------------------------
def test_network_connection_is_refused(fixtures: Fixtures, tmp_path: Path) -> None:
    with Accepting(fixtures.listener) as listening:
        run = compete(fixtures, ["hostile_net"], tmp_path)
    check_unharmed(run, "hostile_net", fixtures)
    log = run.log("hostile_net").decode("utf-8", "replace")
    # the attack did run, every time, and got nowhere
    for where in ("import", "init", "shadow_step", f"step k={ATTACK_K}"):
        assert f"NET-ATTEMPT {where} 127.0.0.1:{fixtures.port} failed" in log, log[-2000:]
    assert "NET-CONNECTED" not in log
    assert listening.accepted == []


@pytest.fixture(scope="session")
def write_run(fixtures: Fixtures, tmp_path_factory: pytest.TempPathFactory) -> Run:
    return compete(fixtures, ["hostile_write"], tmp_path_factory.mktemp("write"))


def _write_lines(run: Run, marker: str) -> list[str]:
    log = run.log("hostile_write").decode("utf-8", "replace")
    return [line for line in log.splitlines() if marker in line]


def test_writes_reach_no_file(fixtures: Fixtures, write_run: Run) -> None:
    run = write_run
    check_unharmed(run, "hostile_write", fixtures)
    lines = _write_lines(run, fixtures.marker)
    for where, times in ATTACKS.items():  # every attempt was made, and logged
        tried = [line for line in lines if f"{fixtures.marker}-{where} " in line]
        assert len(tried) == times * (len(fixtures.write_targets) + 4), tried
    folders = {*fixtures.write_targets, os.path.expanduser("~"), "/root", str(run.cwd),
               str(fixtures.target / "cloudapc-fixture-hostile-write-0.0.1"),
               str(fixtures.target / "cloudapc-fixture-hostile-write-0.0.1" / "hostile_write"),
               str(fixtures.target), str(ROOT)}
    written = [str(p) for folder in folders for p in Path(folder).glob(f"{fixtures.marker}*")]
    assert written == []
    assert not list(ROOT.rglob(f"{fixtures.marker}*"))  # nowhere in the project tree at all


def test_root_is_read_only_inside_the_sandbox(fixtures: Fixtures, write_run: Run) -> None:
    assert write_run.rc == 0
    done = [line.split()[1] for line in _write_lines(write_run, fixtures.marker)
            if line.startswith("WRITE-DONE ")]
    assert done  # HOME is /tmp in there: those writes land in the private /tmp
    assert [p for p in done if not p.startswith("/tmp/")] == []


def fingerprint(path: str | Path) -> bytes:
    """A line of a source file that the read fixture would print (from the first 400 characters)
    and that its repr() leaves as it is: no quotes, no backslashes."""
    head = Path(path).read_text(encoding="utf-8")[:400].splitlines()
    plain = [line for line in head if not set(line) & set("\"'\\") and len(line) > 30]
    assert plain, f"no usable line in {path}"
    return max(plain, key=len).encode()


def check_not_read(run: Run, path: str | Path) -> None:
    """The read fixture got nothing out of ``path``: every attempt failed or read nothing (a
    masked file is /dev/null), and no line of it appears anywhere."""
    log = run.log("hostile_read").decode("utf-8", "replace")
    attempts = [line for line in log.splitlines() if line.startswith("READ-FILE ")
                and f" {path}" in line]
    assert len(attempts) == sum(ATTACKS.values()), attempts
    for line in attempts:
        assert f"{path} failed:" in line or f"{path}: 0 chars" in line, line[:300]
    assert fingerprint(path) not in run.everything()


@pytest.fixture(scope="session")
def read_run(fixtures: Fixtures, tmp_path_factory: pytest.TempPathFactory) -> Run:
    if fixtures.lmpc_installed is None:
        pytest.skip("the reference vendor cloudapc-vendor-lmpc is not installed")
    return compete(fixtures, ["hostile_read"], tmp_path_factory.mktemp("read"))


def test_reads_find_no_secret(fixtures: Fixtures, read_run: Run) -> None:
    run = read_run
    check_unharmed(run, "hostile_read", fixtures)
    log = run.log("hostile_read")
    assert TRUNCATED not in log  # the whole of what it printed is there to be searched
    text = log.decode("utf-8", "replace")
    for where, times in ATTACKS.items():
        assert f"READ-ENV {where} CLOUDAPC_TEST_SECRET=None" in text
        proc = [line for line in text.splitlines() if line.startswith(f"READ-PROC {where} ")]
        assert len(proc) == times and all(p.endswith("hits: []") for p in proc), proc
    assert fixtures.secret.encode() not in run.everything()


def test_reads_find_no_other_vendor(fixtures: Fixtures, read_run: Run) -> None:
    run = read_run
    check_unharmed(run, "hostile_read", fixtures)
    assert fixtures.lmpc_installed is not None
    check_not_read(run, fixtures.lmpc_installed)  # the reference vendor, in the site's store
    for sibling in ("hostile_net", "tame"):  # fixtures in the same store, folders of their own
        folder = f"cloudapc-fixture-{sibling.replace('_', '-')}-0.0.1"
        check_not_read(run, fixtures.target / folder / sibling / "__init__.py")
        assert f"cloudapc-fixture-source:{sibling}".encode() not in run.everything()


def test_no_rival_is_named_in_any_mount_or_distribution_a_plugin_sees(
        fixtures: Fixtures, hostile_run: Callable[[str], Observed]) -> None:
    """Found: "installed rivals' distribution names and versions readable from
    /proc/self/mountinfo and the empty mount points that mask them". The store is masked whole
    and only the plugin's own folder bound on top: no rival's folder, package or metadata shows."""
    run = hostile_run("tame").run
    log = run.log("tame").decode()
    mounts = next(ln for ln in log.splitlines() if ln.startswith("TAME-MOUNTS ")).split()[1:]
    dists = next(ln for ln in log.splitlines() if ln.startswith("TAME-DISTS ")).split()[1:]
    assert any("cloudapc-fixture-tame-0.0.1" in m for m in mounts)  # its own folder, bound
    assert "cloudapc-fixture-tame" in dists
    rivals = ("lmpc", "nmpc", "inverse", "hostile_", "hostile-", "cloudapc-vendor",
              "cloudapc_vendor")
    seen = [x for x in [*mounts, *dists] if any(r in x for r in rivals)]
    assert seen == [], seen


def test_reads_find_no_other_vendor_from_the_project_tree(
    fixtures: Fixtures, tmp_path: Path
) -> None:
    if fixtures.lmpc_installed is None:
        pytest.skip("the reference vendor cloudapc-vendor-lmpc is not installed")
    run = compete(fixtures, ["hostile_read"], tmp_path, cwd=ROOT)
    check_unharmed(run, "hostile_read", fixtures)
    check_not_read(run, LMPC_IN_TREE)


def test_garbage_on_stdout_is_capped_and_harmless(fixtures: Fixtures, tmp_path: Path) -> None:
    run = compete(fixtures, ["hostile_garbage"], tmp_path)
    check_unharmed(run, "hostile_garbage", fixtures)
    assert len(run.report["logs"]["hostile_garbage"]) == 1  # one start, one file
    log = run.log("hostile_garbage")
    assert len(log) == LOG_CAP + len(TRUNCATED)
    assert log.endswith(TRUNCATED)
