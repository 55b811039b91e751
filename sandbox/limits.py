"""A sandbox's per-process resource limits: set from outside before its interpreter starts, and
read back from outside at every start.

The platform puts ``prlimit`` (util-linux) in front of the host's interpreter, inside bubblewrap's
namespaces: the limits are in force from the interpreter's first instruction, every process of
the sandbox inherits them, soft and hard alike, and with no capability left nobody inside can
raise them. After the start the platform reads ``/proc/PID/limits`` of every process of the
sandbox and refuses one whose limits are looser than documented (:func:`limits_problem`). The
host's own :func:`hold_limits` only lowers what may not be lowered yet (a host started some other
way); nothing depends on it.

``RLIMIT_NPROC`` is set inside the sandbox's user namespace, where it counts the sandbox's own
processes, not all of the platform user's; it does not bind a platform run as root, which the
sandbox's pids cgroup does.
"""

from __future__ import annotations

import os
import resource
import shutil
from collections.abc import Iterable
from dataclasses import dataclass

MIB = 1 << 20
#: "unlimited", as read here: above every finite limit (``resource.RLIM_INFINITY`` is -1)
UNLIMITED = 1 << 64


def _finite(value: int) -> int:
    return UNLIMITED if value == resource.RLIM_INFINITY else value


@dataclass(frozen=True, slots=True)
class Limits:
    """Per-sandbox resource limits: ``memory_mb`` and ``processes`` bind the whole sandbox
    (its cgroup), the others each process in it (rlimits); ``tmp_mb`` each of its tmpfs."""

    memory_mb: int = 1024
    address_space_mb: int = 4096
    cpu_seconds: int = 900
    file_size_mb: int = 16
    open_files: int = 64
    processes: int = 64
    tmp_mb: int = 64


@dataclass(frozen=True, slots=True)
class Rlimit:
    """One rlimit as the platform sets it and as ``/proc/PID/limits`` shows it."""

    what: str        # how a message names it
    resource: int    # resource.RLIMIT_*
    option: str      # prlimit's option
    proc_name: str   # its row in /proc/PID/limits
    unit: int        # bytes per unit of the Limits field (1 for counts and seconds)
    shown_unit: str


RLIMITS: dict[str, Rlimit] = {
    "address_space_mb": Rlimit("address space", resource.RLIMIT_AS, "--as",
                               "Max address space", MIB, "MiB"),
    "cpu_seconds": Rlimit("CPU time", resource.RLIMIT_CPU, "--cpu", "Max cpu time", 1, "s"),
    "file_size_mb": Rlimit("file size", resource.RLIMIT_FSIZE, "--fsize", "Max file size",
                           MIB, "MiB"),
    "open_files": Rlimit("open files", resource.RLIMIT_NOFILE, "--nofile", "Max open files", 1,
                         ""),
    "processes": Rlimit("processes", resource.RLIMIT_NPROC, "--nproc", "Max processes", 1,
                        ""),
    "core": Rlimit("core dumps", resource.RLIMIT_CORE, "--core", "Max core file size", 1,
                   "bytes"),
}


def documented(limits: Limits) -> dict[str, int]:
    """Each rlimit's documented value, in the kernel's units (bytes, seconds, counts)."""
    out = {key: getattr(limits, key) * r.unit for key, r in RLIMITS.items() if key != "core"}
    out["core"] = 0
    return out


def wanted(limits: Limits) -> dict[str, int]:
    """What to set: the documented value, or the platform's own hard limit where that is lower
    (a process cannot raise its hard limit without a capability)."""
    out = {}
    for key, value in documented(limits).items():
        out[key] = min(value, _finite(resource.getrlimit(RLIMITS[key].resource)[1]))
    return out


class LimitsUnavailable(RuntimeError):
    """``prlimit`` is not installed, so the limits cannot be set from outside."""


def prlimit_command(limits: Limits) -> list[str]:
    """``prlimit --as=N:N ... --``: what runs in front of the host's interpreter."""
    binary = shutil.which("prlimit", path="/usr/bin:/bin")
    if binary is None:
        raise LimitsUnavailable("prlimit (util-linux) is not installed, so a sandbox's limits "
                                "cannot be set from outside it: install util-linux")
    return [binary, *(f"{RLIMITS[k].option}={v}:{v}" for k, v in wanted(limits).items()), "--"]


def hold_limits(limits: Limits) -> None:
    """Lower this process's rlimits to the documented ones where they are not yet (the host
    calls it before it imports the plugin; prlimit has normally set them all already)."""
    for key, value in wanted(limits).items():
        which = RLIMITS[key].resource
        soft, hard = (_finite(v) for v in resource.getrlimit(which))
        if soft > value or hard > value:
            resource.setrlimit(which, (value, value))


def _number(text: str) -> int:
    return UNLIMITED if text == "unlimited" else int(text)


def read_limits(pid: int) -> dict[str, tuple[int, int]]:
    """The soft and hard value of each of :data:`RLIMITS` in force in process ``pid``, from
    ``/proc/PID/limits`` (OSError if the process is gone)."""
    with open(f"/proc/{pid}/limits") as f:
        text = f.read()
    by_row = {r.proc_name: key for key, r in RLIMITS.items()}
    out = {}
    for line in text.splitlines()[1:]:
        name = line[:26].strip()
        fields = line[26:].split()
        if name in by_row and len(fields) >= 2:
            out[by_row[name]] = (_number(fields[0]), _number(fields[1]))
    return out


def _shown(key: str, value: int) -> str:
    r = RLIMITS[key]
    if value >= UNLIMITED:
        return "unlimited"
    if value % r.unit:
        return f"{value} bytes"
    return f"{value // r.unit} {r.shown_unit}".rstrip()


def limits_problem(pids: Iterable[int], limits: Limits) -> str | None:
    """Why the sandbox whose processes are ``pids`` is not held to ``limits``, naming the first
    limit looser than documented and the process it was read off; None when all hold. A limit
    lower than documented (the plugin lowered its own) holds."""
    want = documented(limits)
    seen = 0
    for pid in pids:
        try:
            found = read_limits(pid)
        except OSError:
            continue  # gone since it was listed
        seen += 1
        for key, value in want.items():
            loosest = max(found.get(key, (UNLIMITED, UNLIMITED)))
            if loosest > value:
                return (f"its limit on {RLIMITS[key].what} is {_shown(key, loosest)}, documented "
                        f"{_shown(key, value)} (process {pid}): the limits are set from outside "
                        f"the sandbox and must hold in every process of it")
    return None if seen else "no process of the sandbox is left to read its limits off"


def summary(limits: Limits) -> str:
    """The documented limits in one line, as a start reports them."""
    return ", ".join(f"{RLIMITS[k].what} {_shown(k, v)}" for k, v in documented(limits).items())


# -- the sandbox's processes, seen from outside ----------------------------------------------


def _children(pid: int) -> list[int]:
    out: list[int] = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tasks:
        try:
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out.extend(int(c) for c in f.read().split())
        except OSError:
            continue
    return out


def descendants(pid: int) -> list[int]:
    """``pid``'s children, theirs, and so on (from ``/proc/PID/task/*/children``)."""
    out, todo = [], [pid]
    while todo:
        for child in _children(todo.pop()):
            out.append(child)
            todo.append(child)
    return out


def _pid_namespace(pid: int | str) -> str | None:
    try:
        return os.readlink(f"/proc/{pid}/ns/pid")
    except OSError:
        return None


def sandbox_processes(root: int, cgroup_pids: Iterable[int] = (), isolated: bool = True
                      ) -> list[int]:
    """The processes of a sandbox started as ``root`` (the platform's child): those in its
    cgroup and those descended from ``root``. Isolated, only those in a PID namespace other than
    the platform's (``root`` itself is bubblewrap's monitor, which runs no vendor code);
    unisolated, ``root`` (the host, after its execs) and all of them."""
    found = dict.fromkeys([root, *cgroup_pids, *descendants(root)])
    if not isolated:
        return list(found)
    ours = _pid_namespace("self")
    return [p for p in found if p != root and _pid_namespace(p) not in (None, ours)]
