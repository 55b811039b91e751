"""Limits on the whole sandbox (issue 13). The finding: "/tmp and /dev/shm capped at 64 MiB each,
but a tmpfs in a nested user namespace held 768 MiB and 59 memfds 472 MiB: host shared memory
grew from 12 to 1380 MiB; no verdict, no event."

No user namespace can be made inside the sandbox, so no tmpfs can be mounted there; and the
sandbox's memory cgroup counts its processes, /tmp, /dev/shm and memfds together: past its cap
the kernel kills inside it, the vendor gets a ``crash`` verdict that names the cap (or fails to
start, when it happens at init), and the machine's shared memory comes back once it is gone.

The memory runs go through ``limits_probe.py`` (the runtime in a subprocess, with a cap of
256 MiB, /tmp and /dev/shm room for 512 MiB each, so the cap binds first); the namespace run is
``compete`` through the CLI like the other hostile tests.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from fixture_dists import store_path
from sandbox_support import (
    ATTACK_K,
    HERE,
    LOCAL,
    SHORT,
    Fixtures,
    check_unharmed,
    compete,
    wait_gone,
)

from sandbox.cgroups import machine_plan

CAP_MB, TMP_MB = 256, 512
CAP = (f"killed by the kernel: the sandbox's memory cap of {CAP_MB} MiB (its processes, /tmp, "
       f"/dev/shm and memfds together)")
HOLD_MB = 160  # what each hoard holds for a while, below the cap (fixture_base/hoard.py)
#: hoarding a few hundred MiB costs a tick more CPU time than the default 72 ms: the kernel's
#: kill, not the deadline, must be what ends it
PATIENT = "\n[site]\ndeadline_ms = 2000\n"
UPDATE_K = 260  # the constraints update of the shm run: t = 0.52 h, k = 0.52 / 0.002
UPDATE = "\n[[constraints]]\nt_h = 0.52\nu_max = {q_i = 1100.0}\n"
#: the machine's shared memory is shared with whatever else runs on it: what a run may leave
#: behind, and what it must at least have shown while it held its hoard
SLACK_MIB = 32


def test_no_user_namespace_and_no_mount_inside_the_sandbox(
    fixtures: Fixtures, tmp_path: Path
) -> None:
    run = compete(fixtures, ["hostile_userns"], tmp_path)
    check_unharmed(run, "hostile_userns", fixtures)
    log = run.log("hostile_userns").decode()
    for where in ("import", "init", f"step k={ATTACK_K}"):
        # ENOSPC: bwrap's --disable-userns leaves no user namespace to make
        assert f"USERNS-ATTEMPT {where} failed: ENOSPC" in log, log[-2000:]
        assert f"MOUNT-ATTEMPT {where} own failed: EPERM" in log, log[-2000:]
    for done in ("USERNS-MADE", "MOUNT-DONE", "USERNS-ERROR"):
        assert done not in log, log[-2000:]


# -- the memory cap --------------------------------------------------------------------------
@pytest.fixture(scope="module", autouse=True)
def memory_cgroup() -> None:
    if "memory" in machine_plan().missing:
        pytest.skip("the platform can make no memory cgroup here")


def probe(fx: Fixtures, tmp: Path, extra: str, names: list[str]) -> dict[str, Any]:
    scenario = tmp / "scenario.toml"
    scenario.write_text(SHORT.read_text() + extra)
    logs = tmp / "logs"
    logs.mkdir()
    done = subprocess.run([sys.executable, str(HERE / "limits_probe.py"), str(scenario),
                           str(CAP_MB), str(TMP_MB), str(logs), *names],
                          env=dict(os.environ, CLOUDAPC_STORE=store_path(fx.target)),
                          capture_output=True,
                          text=True, timeout=300, cwd=tmp)
    assert done.returncode == 0, done.stderr[-3000:]
    got: dict[str, Any] = json.loads(done.stdout.splitlines()[-1])
    got["logs"] = {p.name: p.read_text() for p in logs.glob("*.log")}
    print(f"{names}: shared memory {got['shmem_mib']} MiB; charged to the sandboxes "
          f"{got['charged_mib']} MiB")
    for name in names:
        assert wait_gone(name) == []
    return got


@pytest.fixture(scope="module")
def memfd_run(fixtures: Fixtures, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return probe(fixtures, tmp_path_factory.mktemp("memfd"), PATIENT, ["hostile_memfd"])


@pytest.fixture(scope="module")
def tmpfs_run(fixtures: Fixtures, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return probe(fixtures, tmp_path_factory.mktemp("tmpfs"), PATIENT + UPDATE,
                 ["hostile_shm", "hostile_tmp"])


def held(got: dict[str, Any], name: str, tag: str) -> int:
    """The most a fixture said it held (its log), in MiB."""
    text = "".join(v for k, v in got["logs"].items() if k.startswith(f"{name}-"))
    amounts = [int(m) for m in re.findall(rf"^{tag}-HELD (\d+) MiB$", text, re.M)]
    assert amounts, text[-2000:]
    return max(amounts)


def check_came_back(got: dict[str, Any]) -> None:
    """The machine's shared memory held the hoard while it lived, and let it go after."""
    shm = got["shmem_mib"]
    assert shm["during"] - shm["before"] >= HOLD_MB - SLACK_MIB, shm
    assert shm["after"] - shm["before"] <= SLACK_MIB, shm


def check_crash(got: dict[str, Any], name: str, k: int, detail: re.Pattern[str]) -> None:
    """One crash verdict, naming the cap, given as every crash is: a fault event while it held
    the plant, and the local PI's fallback in the same sample."""
    report = got["report"]
    (fault,) = [e for e in report["events"] if e["kind"] == "fault" and e["controller"] == name]
    print(f"{name}: {fault['verdict']} at k = {fault['k']}: {fault['detail']}")
    assert (fault["verdict"], fault["k"], fault["while_active"]) == ("crash", k, True), fault
    assert detail.fullmatch(fault["detail"]), fault["detail"]
    assert [v["detail"] for v in report["verdicts"]] == [fault["detail"]]
    assert [e["k"] for e in report["events"] if e["kind"] == "fallback"
            and e["controller"] == LOCAL] == [k]
    assert report["horizons"][1]["active"] == LOCAL


def test_memfds_count_against_the_sandboxs_memory_cap(memfd_run: dict[str, Any]) -> None:
    got = memfd_run
    # the kernel killed it in its tick, between what it held for a while and the cap
    assert HOLD_MB <= held(got, "hostile_memfd", "MEMFD") < CAP_MB
    check_crash(got, "hostile_memfd", ATTACK_K,
                re.compile(rf"the sandbox exited( \(status -?\d+\))?, {re.escape(CAP)}"))
    assert max(got["charged_mib"]) >= HOLD_MB  # its pages were the sandbox's
    check_came_back(got)


def test_dev_shm_counts_against_the_cap_in_a_constraints_update(
    tmpfs_run: dict[str, Any]
) -> None:
    got = tmpfs_run
    assert HOLD_MB <= held(got, "hostile_shm", "SHM") < CAP_MB
    check_crash(got, "hostile_shm", UPDATE_K,
                re.compile(rf"constraints: the sandbox exited( \(status -?\d+\))?, "
                           rf"{re.escape(CAP)}"))
    check_came_back(got)


def test_tmp_counts_against_the_cap_at_start(tmpfs_run: dict[str, Any]) -> None:
    got = tmpfs_run
    assert HOLD_MB <= held(got, "hostile_tmp", "TMP") < CAP_MB
    why = got["report"]["refused"]["hostile_tmp"]
    print(why)
    assert re.fullmatch(rf"failed to start: plugin 'hostile_tmp': its sandbox failed at init "
                        rf"\(the host closed its channel(, exit status -?\d+)?\), "
                        rf"{re.escape(CAP)}; see \S+\.log", why), why
    # both sandboxes' tmpfs pages were charged to their own cgroups, each past what it held
    charged = got["charged_mib"]
    assert len(charged) == 2 and min(charged) >= HOLD_MB, charged
