"""The sandbox's memory cap through the runtime: ``compete`` in this process with the limits
given (which the CLI does not set), while a thread samples the machine's shared memory
(``/proc/meminfo`` Shmem) and the shared memory charged to each sandbox's memory cgroup
(``memory.stat`` shmem); then one JSON line: the competition's JSON report, and those figures.

    CLOUDAPC_STORE=<the fixtures' store> python limits_probe.py SCENARIO MEMORY_MB TMP_MB \
        LOG_DIR NAME...

Not a test module: ``test_sandbox_limits.py`` runs it in a subprocess, so that the fixture
plugins are never imported into the test process.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from pathlib import Path

from cloudapc.market import SandboxSettings
from cloudapc.report.summary import report
from cloudapc.runtime import Hosting, compete
from cloudapc.scenarios import load_scenario
from sandbox.cgroups import machine_plan, platform_groups
from sandbox.limits import Limits

MIB = 1 << 20
LOOK_S = 0.01
SETTLE_S = 5.0  # how long the machine's shared memory may take to come back


def shmem_mib() -> float:
    for line in Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("Shmem:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no Shmem in /proc/meminfo")


def charged_mib() -> dict[str, float]:
    """The shared memory (tmpfs and memfd pages) charged to each of this process's sandbox
    memory cgroups now, by group name."""
    parent = machine_plan().parents.get("memory")
    out = {}
    for group in platform_groups(os.getpid()):
        if group.parent != parent:
            continue
        try:
            stat = dict(line.split() for line in (group / "memory.stat").read_text().splitlines())
        except OSError:
            continue  # removed meanwhile
        out[group.name] = int(stat["shmem"]) / MIB
    return out


class Sampler(threading.Thread):
    """The highest of each figure while the competition runs."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.done = threading.Event()
        self.shmem_max = 0.0
        self.charged_max: dict[str, float] = {}

    def run(self) -> None:
        while not self.done.is_set():
            self.shmem_max = max(self.shmem_max, shmem_mib())
            for name, mib in charged_mib().items():
                self.charged_max[name] = max(self.charged_max.get(name, 0.0), mib)
            time.sleep(LOOK_S)


def main(argv: list[str]) -> int:
    scenario_path, memory_mb, tmp_mb, log_dir, *names = argv
    limits = Limits(memory_mb=int(memory_mb), tmp_mb=int(tmp_mb))
    hosting = Hosting(sandbox=SandboxSettings(limits=limits, log_dir=Path(log_dir)))
    before = shmem_mib()
    sampler = Sampler()
    sampler.start()
    try:
        c = compete(load_scenario(scenario_path), names, alone=False, hosting=hosting)
    finally:
        sampler.done.set()
        sampler.join()
    end = time.monotonic() + SETTLE_S
    after = shmem_mib()
    while after > before + 16 and time.monotonic() < end:
        time.sleep(0.1)
        after = shmem_mib()
    print(json.dumps({"report": report(c), "limits": {"memory_mb": limits.memory_mb,
                                                      "tmp_mb": limits.tmp_mb},
                      "shmem_mib": {"before": before, "during": sampler.shmem_max,
                                    "after": after},
                      "charged_mib": sorted(sampler.charged_max.values())}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
