"""The isolation a sandbox host runs in: bubblewrap where it works, resource limits always.

With bwrap: new user, PID, network, IPC, UTS and cgroup namespaces (no network at all, and no
user namespace may be made inside them), a root made only of read-only binds of what Python
needs plus the one plugin, the other vendors' files masked, private size-capped tmpfs /tmp and
/dev/shm, a cleared environment, ``--die-with-parent``, ``--new-session``, every capability
dropped, the host as the namespace's PID 1 (no bubblewrap process beside it to trace) and the
seccomp filter of :mod:`sandbox.seccomp` (no process may trace or read another). Always: the
rlimits of :mod:`sandbox.limits`, set by ``prlimit`` before the host's interpreter starts; and
where the machine lets the platform make cgroups, the sandbox's own (:mod:`sandbox.cgroups`): its
CPU time counted, an equal CPU weight, a cap on its memory (its processes, /tmp, /dev/shm and
memfds together) and on its tasks (root is exempt from ``RLIMIT_NPROC``; a cgroup is not).

The host's interpreter starts with nothing of the plugin's on its path (``-P -s -B``, no
``PYTHONPATH``): no ``.pth``, ``sitecustomize`` or package of the plugin's folder can run or
stand in for the host's code. The host puts the folder on the path, after the platform's own,
only once it has loaded itself (``sandbox.host``).
"""

from __future__ import annotations

import functools
import importlib.machinery
import importlib.util
import os
import shutil
import site
import subprocess
import sys
import sysconfig
from dataclasses import dataclass
from importlib.metadata import EntryPoint, distributions, entry_points
from pathlib import Path

from cloudapc.protocol import ENTRY_POINT_GROUP
from sandbox.cgroups import SandboxCgroup
from sandbox.limits import Limits, prlimit_command
from sandbox.seccomp import SeccompUnavailable, program

#: Environment variables passed into the sandbox: none of them a secret. OPENBLAS_* are set on
#: some processors here because older OpenBLAS builds compute wrongly without them.
PASSED_ENV = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")
#: No user namespace inside the sandbox's own (bwrap 0.8 and later): in one a plugin would hold
#: every capability again, and could mount a tmpfs of any size (docs/sandbox.md). bwrap caps the
#: namespaces its child may make, and checks before it starts the host that making one fails.
NO_NESTED_USERNS = ("--disable-userns", "--assert-userns-disabled")


@dataclass(frozen=True, slots=True)
class Served:
    """The one plugin a sandbox serves, exactly as the platform verified it: the entry point
    ``name`` of the distribution ``distribution`` at ``version``, never whatever else claims
    the name."""

    name: str
    distribution: str
    version: str
    #: its folder in the plugin store (None: the platform's environment, a vendor's own)
    home: str | None = None
    #: the store's folders: none of them is seen inside but ``home``
    store: tuple[str, ...] = ()

    def argv(self) -> list[str]:
        return ["--plugin", self.name, "--distribution", self.distribution,
                "--version", self.version, *(["--home", self.home] if self.home else [])]


def served_entry(served: Served, group: str = ENTRY_POINT_GROUP) -> EntryPoint | None:
    """The served entry point, found by its distribution and version (in its store folder if
    it has one), not by its name alone."""
    found = (ep for d in distributions(path=[served.home]) for ep in d.entry_points
             if ep.group == group) if served.home else entry_points(group=group)
    for ep in found:
        dist = ep.dist
        if (ep.name == served.name and dist is not None
                and dist.metadata["Name"] == served.distribution
                and dist.version == served.version):
            return ep
    return None


def plugin_home(served: Served) -> str | None:
    """The folder holding the plugin's distribution (its store folder, its site-packages, or a
    --target folder)."""
    if served.home:
        return served.home
    ep = served_entry(served)
    return None if ep is None or ep.dist is None else str(ep.dist.locate_file(""))


#: how the host's interpreter starts: no safe-path entry (the working directory), no user site,
#: no bytecode written, a hash-based pyc always checked against its source; nothing of the
#: plugin's is on its path until the host puts it there
HOST_FLAGS = ("-P", "-s", "-B", "--check-hash-based-pycs", "always")


def host_command() -> list[str]:
    """The host's interpreter and module, before its arguments."""
    return [sys.executable, *HOST_FLAGS, "-m", "sandbox.host"]


def sandbox_env() -> dict[str, str]:
    """The whole environment a vendor sees: no platform secrets, no paths (the host is told
    its plugin's folder, and puts it on the path itself after the platform's own)."""
    env = {
        "PATH": "/usr/bin:/bin", "HOME": "/tmp", "TMPDIR": "/tmp", "LANG": "C.UTF-8",
        "PYTHONNOUSERSITE": "1", "PYTHONDONTWRITEBYTECODE": "1", "PYTHONHASHSEED": "0",
        "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
    }
    env.update({k: os.environ[k] for k in PASSED_ENV if k in os.environ})
    return env


@functools.cache
def bwrap() -> str | None:
    """The bwrap binary if it is installed and can make the namespaces here, else None."""
    path = shutil.which("bwrap")
    if path is None:
        return None
    # the options bwrap_command relies on, 0.8's --disable-userns and the seccomp filter among
    # them: an older bwrap, or a machine with no filter here, fails the probe, and nothing
    # vendor-supplied runs (fail closed)
    try:
        fd = seccomp_fd()
    except SeccompUnavailable:
        return None
    probe = [path, "--unshare-all", "--unshare-user", *NO_NESTED_USERNS, "--die-with-parent",
             "--as-pid-1", "--seccomp", str(fd), "--ro-bind", "/", "/", "--proc", "/proc",
             "--dev", "/dev", "--cap-drop", "ALL", "--", "/bin/true"]
    try:
        ok = subprocess.run(probe, capture_output=True, timeout=10, pass_fds=(fd,)
                            ).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        ok = False
    finally:
        os.close(fd)
    return path if ok else None


def seccomp_fd() -> int:
    """A pipe's read end holding the seccomp program, for bwrap's ``--seccomp`` (the caller
    passes it to bwrap and closes it); :class:`SeccompUnavailable` where there is none."""
    data = program()
    r, w = os.pipe()
    try:
        os.write(w, data)  # far below a pipe's buffer: never blocks
    finally:
        os.close(w)
    return r


def module_paths(ep: EntryPoint, home: str | None = None) -> list[str]:
    """Where an entry point's top-level module lives (in ``home`` if given), found without
    importing it."""
    top = ep.value.split(":")[0].split(".")[0].strip()
    try:
        spec = (importlib.machinery.PathFinder.find_spec(top, [home]) if home
                else importlib.util.find_spec(top))
    except (ValueError, ImportError):  # a name no finder takes (``__main__``, ``""``)
        return []
    if spec is None:
        return []
    if spec.submodule_search_locations:
        return [str(p) for p in spec.submodule_search_locations]
    return [spec.origin] if spec.origin else []


def _python_paths() -> list[str]:
    """The Python installation and the platform's own packages: never arbitrary ``sys.path``
    entries (``python -m`` puts the working directory there, with whatever lies in it)."""
    paths = {sys.base_prefix, sys.prefix, sys.exec_prefix}
    for scheme in (sysconfig.get_paths(), sysconfig.get_paths(vars={"base": sys.base_prefix})):
        paths.update(v for k, v in scheme.items() if k in ("stdlib", "platstdlib", "purelib",
                                                            "platlib"))
    paths.update(site.getsitepackages())
    for package in ("cloudapc", "sandbox", "pydantic", "pluggy"):
        spec = importlib.util.find_spec(package)
        if spec is not None and spec.submodule_search_locations:
            paths.update(str(p) for p in spec.submodule_search_locations)
    return sorted(paths)


@functools.cache
def _owners() -> dict[str, frozenset[str]]:
    """Every installed distribution's top-level entries (from its RECORD), with their owners.
    Read once per process: the RECORD lines are split by hand, which is ten times faster than
    ``Distribution.files``."""
    owners: dict[str, set[str]] = {}
    for dist in distributions():
        name = dist.metadata["Name"]
        record = dist.read_text("RECORD") or ""
        base = str(dist.locate_file(""))
        tops = {line.split(",", 1)[0].split("/", 1)[0] for line in record.splitlines()}
        for top in tops:
            if top and top not in ("..", "") and not top.endswith(".pth"):
                owners.setdefault(os.path.join(base, top), set()).add(name)
    return {k: frozenset(v) for k, v in owners.items()}


def _other_vendors(served: Served) -> list[str]:
    """Top-level files and folders of every other installed plugin's distribution, to mask.

    A plugin's metadata is the vendor's own text, so only what that distribution alone owns is
    masked, and never anything the platform or the served plugin needs: a plugin whose entry
    point names ``pydantic`` (or a rival's dependency) masks nothing of it.
    """
    mine = served.distribution  # another distribution claiming the name is masked like any
    protected = set(_python_paths())
    ep = served_entry(served)
    if ep is not None:
        protected.update(module_paths(ep, served.home))
    owners = _owners()
    hidden: set[str] = set()
    stores = [os.path.join(os.path.realpath(root), "") for root in served.store]
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        dist = ep.dist
        if dist is None or dist.metadata["Name"] == mine:
            continue
        where = os.path.realpath(str(dist.locate_file("")))
        if any(where.startswith(root) for root in stores):
            continue  # in the store, on this process's path: the store's mask hides it
        name = dist.metadata["Name"]
        candidates = set(module_paths(ep))
        for f in dist.files or ():
            parts = Path(str(f)).parts
            if parts:
                candidates.add(str(dist.locate_file(parts[0])))
        for path in candidates:
            if owners.get(path) == {name} and not any(
                    path == p or p.startswith(path + os.sep) for p in protected):
                hidden.add(path)
    return sorted(p for p in hidden if os.path.exists(p))


def bwrap_command(binary: str, served: Served, inner: list[str], limits: Limits,
                  seccomp: int) -> list[str]:
    """The bwrap command line that runs ``inner`` for ``served``, under the seccomp program
    bwrap reads from file descriptor ``seccomp``."""
    cmd = [binary, "--unshare-all", "--unshare-user", *NO_NESTED_USERNS,
           "--uid", "65534", "--gid", "65534", "--die-with-parent", "--new-session",
           "--as-pid-1", "--seccomp", str(seccomp), "--cap-drop", "ALL", "--clearenv",
           "--proc", "/proc", "--dev", "/dev",
           "--size", str(limits.tmp_mb << 20), "--tmpfs", "/tmp",
           "--size", str(limits.tmp_mb << 20), "--tmpfs", "/dev/shm"]
    for name, value in sandbox_env().items():
        cmd += ["--setenv", name, value]
    for link in ("bin", "lib", "lib64", "sbin"):
        target = os.path.join("/", link)
        if os.path.islink(target):
            cmd += ["--symlink", os.readlink(target), target]
        elif os.path.isdir(target):
            cmd += ["--ro-bind", target, target]
    for path in dict.fromkeys(["/usr", "/etc/ld.so.cache", "/etc/alternatives",
                               *_python_paths()]):
        if os.path.exists(path):
            cmd += ["--ro-bind", path, path]
    for root in served.store:  # masked wherever it lies, then the plugin's own folder shown
        if os.path.isdir(root):
            cmd += ["--tmpfs", root]
    own = [plugin_home(served)]
    ep = served_entry(served)
    if ep is not None:
        own += module_paths(ep, served.home)
    for path in dict.fromkeys(p for p in own if p):
        if os.path.exists(path):
            cmd += ["--ro-bind", path, path]
    for root in served.store:  # the masks too: nothing may be written there
        if os.path.isdir(root):
            cmd += ["--remount-ro", root]
    for path in _other_vendors(served):
        cmd += (["--tmpfs", path] if os.path.isdir(path) else ["--ro-bind", "/dev/null", path])
    # the root bwrap builds is a writable tmpfs: make it read-only, /tmp stays writable
    return [*cmd, "--remount-ro", "/dev", "--remount-ro", "/", "--chdir", "/tmp", "--", *inner]


def launch_command(
    served: Served | None, inner: list[str], limits: Limits, isolated: bool,
    cgroup: SandboxCgroup | None, seccomp: int | None = None,
) -> list[str]:
    """The whole command: join the sandbox's cgroups (a shell that writes its own pid into each,
    then execs), then bwrap around ``inner`` when ``isolated`` (under the seccomp program on
    file descriptor ``seccomp``), with ``prlimit`` in front of ``inner`` in every case: the
    limits hold from its first instruction. Everything started from it stays in the cgroups:
    the platform counts their CPU time and kills what is left in them."""
    cmd = [*prlimit_command(limits), *inner]
    if isolated:
        binary = bwrap()
        if binary is None:
            raise RuntimeError("bwrap is not usable here")
        if served is None or seccomp is None:
            raise RuntimeError("an isolated sandbox serves a plugin under the seccomp filter")
        cmd = bwrap_command(binary, served, cmd, limits, seccomp)
    if cgroup is not None:
        join = 'while [ "$1" != -- ]; do echo $$ > "$1" || exit 126; shift; done; shift; ' \
               'exec "$@"'
        cmd = ["/bin/sh", "-c", join, "sh", *cgroup.join_files, "--", *cmd]
    return cmd
