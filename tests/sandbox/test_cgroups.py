"""The sandbox's cgroups (issue 12): where they are made on a v1, v2 or hybrid machine, and, on
this machine, that the kernel counts every process of a sandbox, caps its memory and its tasks,
and that nothing is left once it stops."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sandbox.cgroups import (
    PREFIX,
    CgroupError,
    Plan,
    SandboxCgroup,
    machine_plan,
    make_plan,
    platform_groups,
)
from sandbox.isolation import launch_command
from sandbox.limits import Limits

V1 = """\
25 1 0:22 / /sys/fs/cgroup ro,nosuid - tmpfs tmpfs ro,mode=755
26 25 0:23 / /sys/fs/cgroup/cpu rw,relatime - cgroup cgroup rw,cpu
27 25 0:24 / /sys/fs/cgroup/cpuacct rw,relatime - cgroup cgroup rw,cpuacct
28 25 0:25 / /sys/fs/cgroup/memory rw,relatime - cgroup cgroup rw,memory
29 25 0:26 / /sys/fs/cgroup/pids rw,relatime - cgroup cgroup rw,pids
30 25 0:27 / /sys/fs/cgroup/unified rw,relatime - cgroup2 cgroup2 rw
"""
V1_OWN = "8:pids:/\n4:memory:/jobs/7\n2:cpuacct:/\n1:cpu:/\n0::/\n"

COMBINED = """\
26 25 0:23 / /sys/fs/cgroup/cpu,cpuacct rw - cgroup cgroup rw,cpu,cpuacct
"""
V2 = "31 1 0:28 / /sys/fs/cgroup rw,nosuid - cgroup2 cgroup2 rw,nsdelegate\n"
#: a container whose cgroup is mounted from its own group: paths are relative to that root
CONTAINER = "40 30 0:29 /docker/abc /sys/fs/cgroup rw - cgroup2 cgroup2 rw\n"


def test_v1_each_control_below_the_platforms_own_group() -> None:
    plan = make_plan(V1, V1_OWN)
    assert plan.version == "v1" and plan.missing == ()
    assert plan.parents == {
        "cpu-weight": Path("/sys/fs/cgroup/cpu"),
        "cpu-time": Path("/sys/fs/cgroup/cpuacct"),
        "memory": Path("/sys/fs/cgroup/memory/jobs/7"),
        "pids": Path("/sys/fs/cgroup/pids")}


def test_v1_with_cpu_and_cpuacct_mounted_together() -> None:
    plan = make_plan(COMBINED, "3:cpu,cpuacct:/a\n")
    assert plan.parents == {"cpu-weight": Path("/sys/fs/cgroup/cpu,cpuacct/a"),
                            "cpu-time": Path("/sys/fs/cgroup/cpu,cpuacct/a")}
    assert plan.missing == ("memory", "pids")


def test_v2_counts_cpu_time_always_and_controls_what_its_parent_hands_down() -> None:
    assert make_plan(V2, "0::/user.slice/u\n", ()) == Plan(
        "v2", {"cpu-time": Path("/sys/fs/cgroup/user.slice/u")})
    plan = make_plan(V2, "0::/user.slice/u\n", ["cpu", "memory", "pids"])
    assert plan.missing == ()
    assert make_plan(CONTAINER, "0::/docker/abc/sub\n").parents["cpu-time"] == Path(
        "/sys/fs/cgroup/sub")


def test_a_hybrid_machine_uses_its_v1_controllers() -> None:
    assert make_plan(V1, V1_OWN, ["cpu"]).version == "v1"


def test_no_cgroup_mounted() -> None:
    plan = make_plan("22 1 0:5 / /proc rw - proc proc rw\n", "0::/\n")
    assert plan == Plan("", {}) and plan.missing == ("cpu-time", "cpu-weight", "memory", "pids")


# -- on this machine ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def plan() -> Plan:
    got = machine_plan()
    if got.missing:
        pytest.skip(f"this machine lets the platform make no {', '.join(got.missing)} cgroup")
    return got


def _run_in(cg: SandboxCgroup, code: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    cmd = launch_command(None, [sys.executable, "-c", code], Limits(), False, cg)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


SPIN_CHILDREN = """
import os, time
def spin(s):
    end = time.process_time() + s
    while time.process_time() < end:
        pass
kids = []
for _ in range(3):
    pid = os.fork()
    if pid == 0:
        os.setsid()          # its own session: it left the process group, not the cgroup
        spin(0.3)
        os._exit(0)
    kids.append(pid)
spin(0.3)
for pid in kids:
    os.waitpid(pid, 0)
"""


def test_cpu_time_of_every_process_in_the_sandbox(plan: Plan) -> None:
    cg = SandboxCgroup(plan, memory_mb=256, max_tasks=16)
    try:
        before = cg.cpu_ns()
        done = _run_in(cg, SPIN_CHILDREN)
        assert done.returncode == 0, done.stderr
        spent = (cg.cpu_ns() - before) / 1e9
        assert 1.15 <= spent <= 2.0, spent  # four processes of 0.3 s each, plus start-up
    finally:
        cg.remove()
    assert cg.dirs == {}


def test_memory_cap_binds_the_whole_sandbox(plan: Plan) -> None:
    """Four processes of 40 MiB each fit the rlimit of each, not the sandbox's 96 MiB."""
    cg = SandboxCgroup(plan, memory_mb=96, max_tasks=16)
    code = ("import os, time\n"
            "for _ in range(3):\n"
            "    if os.fork() == 0:\n"
            "        break\n"
            "block = bytearray(40 << 20)\n"
            "for i in range(0, len(block), 4096):\n"
            "    block[i] = 1\n"
            "time.sleep(1)\n")
    try:
        _run_in(cg, code)
        time.sleep(0.5)
        assert cg.memory_kills() >= 1
    finally:
        cg.remove()


def test_tasks_capped(plan: Plan) -> None:
    cg = SandboxCgroup(plan, memory_mb=256, max_tasks=4)
    code = ("import os, sys, time\n"
            "n = 0\n"
            "for _ in range(10):\n"
            "    try:\n"
            "        if os.fork() == 0:\n"
            "            time.sleep(2)\n"
            "            os._exit(0)\n"
            "        n += 1\n"
            "    except OSError:\n"
            "        break\n"
            "print(n)\n")
    try:
        done = _run_in(cg, code)
        assert done.returncode == 0, done.stderr
        assert int(done.stdout) == 3  # the shell became python: 1 + 3 children = 4 tasks
    finally:
        cg.remove()


def test_remove_kills_what_is_left_and_leaves_no_group(plan: Plan) -> None:
    cg = SandboxCgroup(plan, memory_mb=256, max_tasks=16)
    code = ("import os, time\n"
            "if os.fork() == 0:\n"
            "    os.setsid()\n"
            "    time.sleep(60)\n")
    cmd = launch_command(None, [sys.executable, "-c", code], Limits(), False, cg)
    subprocess.run(cmd, timeout=60, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    # the parent has exited; its detached child sleeps on
    assert cg.pids(), "the detached child should still be in the group"
    dirs = list(cg.dirs.values())
    cg.remove()
    assert not any(d.exists() for d in dirs)
    assert platform_groups(os.getpid()) == []


def test_weights_are_equal(plan: Plan) -> None:
    cg = SandboxCgroup(plan, memory_mb=256, max_tasks=16)
    try:
        weight = cg.dirs["cpu-weight"]
        name = "cpu.shares" if plan.version == "v1" else "cpu.weight"
        assert (weight / name).read_text().strip() == ("1024" if plan.version == "v1" else "100")
    finally:
        cg.remove()


def test_a_group_that_cannot_be_made_is_an_error_naming_the_file(tmp_path: Path) -> None:
    missing = Plan("v1", {"cpu-time": tmp_path / "no" / "such"})
    with pytest.raises(CgroupError, match="cannot make the sandbox's cgroup"):
        SandboxCgroup(missing, 64, 8)


def test_v2_accounting_on_this_machines_unified_hierarchy() -> None:
    """A hybrid machine's cgroup2 mount counts CPU time in ``cpu.stat`` even with no controller
    enabled: the v2 path, for real, where the machine has one."""
    unified = Path("/sys/fs/cgroup/unified")
    if not (unified / "cgroup.procs").exists() or not os.access(unified, os.W_OK):
        pytest.skip("no writable cgroup2 hierarchy here")
    own = Path("/proc/self/cgroup").read_text().splitlines()
    path = next((line.split(":", 2)[2] for line in own if line.startswith("0::")), "/")
    cg = SandboxCgroup(Plan("v2", {"cpu-time": unified / path.lstrip("/")}), 64, 8)
    try:
        assert cg.dirs["cpu-time"].name.startswith(PREFIX)
        done = _run_in(cg, "import time\nend = time.process_time() + 0.3\n"
                           "while time.process_time() < end: pass\n")
        assert done.returncode == 0, done.stderr
        assert 0.25 <= cg.cpu_ns() / 1e9 <= 1.0
    finally:
        cg.remove()


def test_a_process_outside_the_group_or_a_cap_not_held_is_named(plan: Plan) -> None:
    """What a start checks from outside (``SandboxCgroup.problem``): every process of the
    sandbox in each of its groups, and each cap reading back as it was set."""
    cg = SandboxCgroup(plan, memory_mb=256, max_tasks=16)
    proc = None
    try:
        first = next(iter(cg.dirs))
        assert cg.problem([os.getpid()], 256, 16) == \
            f"process {os.getpid()} is not in the sandbox's {first} cgroup"
        cmd = launch_command(None, [sys.executable, "-c", "import time; time.sleep(30)"],
                             Limits(), False, cg)
        proc = subprocess.Popen(cmd)
        deadline = time.monotonic() + 30  # until the shell has joined every group, and execs
        while time.monotonic() < deadline and (
                not cg.pids() or cg.problem(sorted(cg.pids()), 256, 16) is not None):
            time.sleep(0.01)
        pids = sorted(cg.pids())
        assert pids and cg.problem(pids, 256, 16) is None
        if "pids" in cg.dirs:
            (cg.dirs["pids"] / "pids.max").write_text("32")
            assert cg.problem(pids, 256, 16) == ("its cgroup's pids.max reads 32, not 16: the "
                                                 "kernel does not hold the cap it was given")
    finally:
        if proc is not None:
            proc.kill()
            proc.wait()
        cg.remove()
