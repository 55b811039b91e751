"""Kernel resource control of one sandbox: a cgroup of its own for every sandbox start.

What it gives (docs/sandbox.md, "Budgets and shares"):

- ``cpu-time``: the CPU time the kernel accounts to the whole sandbox, every process and thread
  in it (v1 ``cpuacct.usage``, v2 ``cpu.stat`` ``usage_usec``): the tick budget in simulated
  time is counted in it, so a loaded machine does not change a verdict;
- ``cpu-weight``: the same CPU weight for every sandbox (v1 ``cpu.shares`` 1024, v2
  ``cpu.weight`` 100), so a sandbox that spins on every core, or forks 60 spinners, gets no more
  of the machine than one that computes one tick;
- ``memory``: a cap on the memory of the whole sandbox, its tmpfs pages included (v1
  ``memory.limit_in_bytes`` and ``memsw``, v2 ``memory.max`` and ``memory.swap.max``);
- ``pids``: a cap on its tasks (``pids.max``; root is exempt from ``RLIMIT_NPROC``).

Each sandbox's groups are made below the platform's own cgroup in each hierarchy (so the limits
the platform itself runs under still bind its vendors), named ``cloudapc-<platform pid>-<random>``,
and removed with every task in them when the sandbox stops; an empty group left by a platform
that died is removed the next time a platform starts. Cgroup v1 and v2 are both read off
``/proc/self/mountinfo`` and ``/proc/self/cgroup``; v1 is used where its controllers are
mounted (a hybrid machine's empty v2 hierarchy is ignored).
"""

from __future__ import annotations

import functools
import os
import signal
import time
import uuid
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

#: what a sandbox's cgroups can enforce, in the order they are reported
CONTROLS = ("cpu-time", "cpu-weight", "memory", "pids")
#: v1 controller behind each control
_V1 = {"cpu-time": "cpuacct", "cpu-weight": "cpu", "memory": "memory", "pids": "pids"}
#: v2 controller behind each control ("cpu-time" needs none: cpu.stat is always there)
_V2 = {"cpu-weight": "cpu", "memory": "memory", "pids": "pids"}
V1_SHARES = 1024
V2_WEIGHT = 100
#: a sandbox's group is ``cloudapc-<platform pid>-<random>``
PREFIX = "cloudapc-"


@dataclass(frozen=True, slots=True)
class Plan:
    """Where each control's groups are made: ``parents[control]`` is the folder (the platform's
    own cgroup in that hierarchy) under which a sandbox's group goes."""

    version: str  # "v1", "v2", or "" when no cgroup can be used
    parents: dict[str, Path]

    @property
    def missing(self) -> tuple[str, ...]:
        return tuple(c for c in CONTROLS if c not in self.parents)


def _mounts(mountinfo: str) -> list[tuple[str, str, str, set[str]]]:
    """(fstype, mount point, mount root, super options) of every cgroup mount."""
    out = []
    for line in mountinfo.splitlines():
        left, sep, right = line.partition(" - ")
        fields, tail = left.split(), right.split()
        if not sep or len(fields) < 5 or len(tail) < 3 or not tail[0].startswith("cgroup"):
            continue
        out.append((tail[0], fields[4], fields[3], set(tail[2].split(","))))
    return out


def _own(cgroup: str) -> dict[str, str]:
    """This process's cgroup per v1 controller, and under the key "" its v2 cgroup."""
    own: dict[str, str] = {}
    for line in cgroup.splitlines():
        _, controllers, path = (line.split(":", 2) + ["", ""])[:3]
        for name in controllers.split(",") if controllers else [""]:
            own[name] = path
    return own


def _below(mount: str, root: str, path: str) -> Path:
    """The folder of cgroup ``path`` in a hierarchy mounted at ``mount`` from ``root``."""
    rel = os.path.relpath(path, root) if path.startswith(root) else "."
    return Path(mount) / ("" if rel == "." else rel)


def make_plan(mountinfo: str, cgroup: str, v2_enabled: Iterable[str] = ()) -> Plan:
    """Where each control would live, from the text of ``/proc/self/mountinfo`` and
    ``/proc/self/cgroup``; ``v2_enabled``: the controllers a v2 parent hands its children."""
    own = _own(cgroup)
    mounts = _mounts(mountinfo)
    parents: dict[str, Path] = {}
    for fstype, point, root, options in mounts:
        if fstype != "cgroup":
            continue
        for control, controller in _V1.items():
            if controller in options and controller in own and control not in parents:
                parents[control] = _below(point, root, own[controller])
    if "cpu-time" in parents:
        return Plan("v1", parents)
    for fstype, point, root, _ in mounts:
        if fstype == "cgroup2" and "" in own:
            base = _below(point, root, own[""])
            parents = {"cpu-time": base}
            parents.update({c: base for c, name in _V2.items() if name in set(v2_enabled)})
            return Plan("v2", parents)
    return Plan("", {})


def _v2_enabled(mountinfo: str, cgroup: str) -> set[str]:
    """The controllers the platform's own v2 cgroup can hand to children: enabling them in its
    ``subtree_control`` works only where it holds no process of its own (or is the root)."""
    plan = make_plan(mountinfo, cgroup, ())
    if plan.version != "v2":
        return set()
    base = plan.parents["cpu-time"]
    try:
        available = set((base / "cgroup.controllers").read_text().split())
        wanted = available & set(_V2.values())
        enabled = set((base / "cgroup.subtree_control").read_text().split())
        for name in wanted - enabled:
            try:
                (base / "cgroup.subtree_control").write_text(f"+{name}")
            except OSError:
                pass
        return set((base / "cgroup.subtree_control").read_text().split())
    except OSError:
        return set()


class CgroupError(OSError):
    """A sandbox's cgroup could not be made; the message says which file refused."""


class SandboxCgroup:
    """The cgroups of one sandbox start. :meth:`join_files` are the ``cgroup.procs`` a new
    process writes its pid to before it execs; :meth:`cpu_ns` is the sandbox's CPU time."""

    def __init__(self, plan: Plan, memory_mb: int, max_tasks: int) -> None:
        self.plan = plan
        name = f"{PREFIX}{os.getpid()}-{uuid.uuid4().hex[:8]}"
        self.dirs: dict[str, Path] = {c: p / name for c, p in plan.parents.items()}
        self._cpu_fd = -1
        made: list[Path] = []
        try:
            for path in dict.fromkeys(self.dirs.values()):
                path.mkdir()
                made.append(path)
            self._configure(memory_mb, max_tasks)
            usage = "cpuacct.usage" if plan.version == "v1" else "cpu.stat"
            self._cpu_fd = os.open(self.dirs["cpu-time"] / usage, os.O_RDONLY | os.O_CLOEXEC)
        except OSError as exc:
            for path in reversed(made):
                try:
                    path.rmdir()
                except OSError:
                    pass
            raise CgroupError(f"cannot make the sandbox's cgroup ({exc.strerror or exc}: "
                              f"{exc.filename or ''})") from None

    def _configure(self, memory_mb: int, max_tasks: int) -> None:
        d, mb = self.dirs, 1 << 20
        v1 = self.plan.version == "v1"
        if "cpu-weight" in d:
            _write(d["cpu-weight"], "cpu.shares" if v1 else "cpu.weight",
                   V1_SHARES if v1 else V2_WEIGHT)
        if "memory" in d:
            if v1:
                _write(d["memory"], "memory.limit_in_bytes", memory_mb * mb)
                if (d["memory"] / "memory.memsw.limit_in_bytes").exists():  # no swap escape
                    _write(d["memory"], "memory.memsw.limit_in_bytes", memory_mb * mb)
            else:
                _write(d["memory"], "memory.max", memory_mb * mb)
                if (d["memory"] / "memory.swap.max").exists():
                    _write(d["memory"], "memory.swap.max", 0)
        if "pids" in d:
            _write(d["pids"], "pids.max", max_tasks)

    @property
    def join_files(self) -> list[str]:
        return [str(p / "cgroup.procs") for p in dict.fromkeys(self.dirs.values())]

    def cpu_ns(self) -> int:
        """CPU time of every task the sandbox ever held, in ns (one pread: about 1 us)."""
        raw = os.pread(self._cpu_fd, 4096, 0)
        if self.plan.version == "v1":
            return int(raw)
        for line in raw.decode().splitlines():
            key, _, value = line.partition(" ")
            if key == "usage_usec":
                return int(value) * 1000
        raise CgroupError("cpu.stat has no usage_usec")

    def memory_kills(self) -> int:
        """How many tasks the kernel killed for the sandbox's memory cap (0 without one)."""
        path = self.dirs.get("memory")
        if path is None:
            return 0
        name, key = (("memory.oom_control", "oom_kill") if self.plan.version == "v1"
                     else ("memory.events", "oom_kill"))
        try:
            for line in (path / name).read_text().splitlines():
                k, _, v = line.partition(" ")
                if k == key:
                    return int(v)
        except (OSError, ValueError):
            pass
        return 0

    def problem(self, pids: Iterable[int], memory_mb: int, max_tasks: int) -> str | None:
        """Why the sandbox's processes ``pids`` are not held by these groups as set, read off
        the groups' own files: a process outside a group, or a cap the kernel does not hold
        at ``memory_mb`` and ``max_tasks``; None when they are."""
        members = {c: self._procs(path) for c, path in self.dirs.items()}
        for pid in pids:
            for control, inside in members.items():
                if pid not in inside:
                    return f"process {pid} is not in the sandbox's {control} cgroup"
        v1 = self.plan.version == "v1"
        caps = []
        if "memory" in self.dirs:
            caps.append(("memory", "memory.limit_in_bytes" if v1 else "memory.max",
                         memory_mb << 20))
        if "pids" in self.dirs:
            caps.append(("pids", "pids.max", max_tasks))
        for control, name, want in caps:
            raw = _read(str(self.dirs[control] / name)).strip()
            if raw != str(want):
                return (f"its cgroup's {name} reads {raw or 'nothing'}, not {want}: the "
                        f"kernel does not hold the cap it was given")
        return None

    @staticmethod
    def _procs(path: Path) -> set[int]:
        try:
            return {int(p) for p in (path / "cgroup.procs").read_text().split()}
        except (OSError, ValueError):
            return set()

    def pids(self) -> set[int]:
        """Every process in the groups now."""
        return set().union(*(self._procs(path) for path in self.dirs.values()))

    def kill_all(self) -> None:
        """SIGKILL every task still in the groups (one that left the process group too)."""
        for pid in self.pids():
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass

    def remove(self, wait_s: float = 2.0) -> None:
        """Kill what is left and remove the groups, waiting for dying tasks to leave them."""
        if self._cpu_fd >= 0:
            os.close(self._cpu_fd)
            self._cpu_fd = -1
        deadline = time.monotonic() + wait_s
        for path in reversed(list(dict.fromkeys(self.dirs.values()))):
            while True:
                self.kill_all()
                try:
                    path.rmdir()
                    break
                except FileNotFoundError:
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        break
                    time.sleep(0.01)
        self.dirs = {}


def _write(folder: Path, name: str, value: int) -> None:
    (folder / name).write_text(str(value))


def _read(path: str) -> str:
    try:
        return Path(path).read_text()
    except OSError:
        return ""


def _sweep(plan: Plan) -> None:
    """Remove the empty groups of platforms that are gone (killed before they could)."""
    for parent in set(plan.parents.values()):
        try:
            found = [p for p in parent.iterdir() if p.name.startswith(PREFIX) and p.is_dir()]
        except OSError:
            continue
        for path in found:
            pid = path.name[len(PREFIX):].split("-", 1)[0]
            if pid.isdigit() and not Path(f"/proc/{pid}").exists():
                try:
                    path.rmdir()
                except OSError:
                    pass


def platform_groups(pid: int) -> list[Path]:
    """Every sandbox group platform process ``pid`` has made and not removed yet."""
    plan = machine_plan()
    return sorted(p for parent in set(plan.parents.values())
                  for p in parent.glob(f"{PREFIX}{pid}-*") if p.is_dir())


@functools.cache
def machine_plan() -> Plan:
    """This machine's plan, checked once per process by making (and removing) a probe group
    with every control: a control whose group cannot be made or set is reported missing."""
    mountinfo, cgroup = _read("/proc/self/mountinfo"), _read("/proc/self/cgroup")
    plan = make_plan(mountinfo, cgroup, _v2_enabled(mountinfo, cgroup))
    if not plan.version:
        return plan
    _sweep(plan)
    usable: dict[str, Path] = {}
    for control, parent in plan.parents.items():  # every group needs the CPU time beside it
        try:
            probe = SandboxCgroup(Plan(plan.version, {"cpu-time": plan.parents["cpu-time"],
                                                      control: parent}), 64, 8)
        except CgroupError:
            continue
        probe.remove()
        usable[control] = parent
    return Plan(plan.version, usable) if "cpu-time" in usable else Plan("", {})
