"""One start of a vendor's sandbox as processes of the machine: its cgroup, the command that runs
the host (``prlimit``, then bubblewrap under the seccomp filter: :mod:`sandbox.isolation`), the
two pipes it speaks the wire on, the log its prints go to; once it is up, its limits read from
outside (:mod:`sandbox.limits`); and its end, every process of it killed and its cgroup removed.
``lifecycle.py`` holds a session's starts one after another; ``sandboxed.py`` speaks the wire
over them."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
from dataclasses import asdict
from pathlib import Path

from cloudapc.market.channel import Channel, drain
from cloudapc.market.isolation import SandboxSettings
from sandbox.cgroups import CgroupError, SandboxCgroup, machine_plan
from sandbox.isolation import Served, host_command, launch_command, sandbox_env, seccomp_fd
from sandbox.limits import LimitsUnavailable, limits_problem, sandbox_processes, summary


class StartError(OSError):
    """The sandbox's processes could not be started: one line, naming what refused."""


class SandboxProcess:
    """The processes of one sandbox start and its cgroup (None where the machine lets the
    platform make none)."""

    def __init__(self, proc: subprocess.Popen[bytes], cgroup: SandboxCgroup | None,
                 isolated: bool) -> None:
        self.proc = proc
        self.cgroup = cgroup
        self.isolated = isolated

    @classmethod
    def start(cls, served: Served, settings: SandboxSettings, isolated: bool,
              log_path: Path | None) -> tuple[SandboxProcess, Channel]:
        """Start the host for ``served`` and the thread that drains its prints into
        ``log_path``; the process and the channel to it. :class:`StartError` if it cannot
        be started (nothing is left running then)."""
        to_host_r, wfd = os.pipe()
        rfd, from_host_w = os.pipe()
        log_r, log_w = os.pipe()
        channel = Channel(rfd, wfd)
        inner = [*host_command(), *served.argv(), "--rfd", str(to_host_r),
                 "--wfd", str(from_host_w), "--limits", json.dumps(asdict(settings.limits))]
        cgroup: SandboxCgroup | None = None
        filter_fd = -1
        proc: subprocess.Popen[bytes] | None = None
        try:
            plan = machine_plan()
            cgroup = SandboxCgroup(plan, settings.limits.memory_mb,
                                   settings.limits.processes) if plan.version else None
            filter_fd = seccomp_fd() if isolated else -1
            cmd = launch_command(served, inner, settings.limits, isolated, cgroup,
                                 filter_fd if filter_fd >= 0 else None)
            passed = (to_host_r, from_host_w, *([filter_fd] if filter_fd >= 0 else []))
            proc = subprocess.Popen(cmd, pass_fds=passed, stdin=subprocess.DEVNULL,
                                    stdout=log_w, stderr=log_w, start_new_session=True,
                                    cwd="/", env=sandbox_env())
            threading.Thread(target=drain, args=(log_r, log_path), daemon=True).start()
        except BaseException as exc:  # nothing of a start that failed is left behind
            if proc is not None:
                cls(proc, cgroup, isolated).kill()
            elif cgroup is not None:
                cgroup.remove()
            channel.close()
            os.close(log_r)
            if not isinstance(exc, CgroupError | LimitsUnavailable | OSError):
                raise
            what = "" if isinstance(exc, CgroupError | LimitsUnavailable) else \
                "cannot start its sandbox: "
            raise StartError(f"{what}{exc}") from None
        finally:  # the host has its ends (or there is no host)
            for fd in (to_host_r, from_host_w, log_w, filter_fd):
                if fd >= 0:
                    os.close(fd)
        assert proc is not None
        return cls(proc, cgroup, isolated), channel

    # -- what the platform reads of it ---------------------------------------------------
    def cpu_ns(self) -> int | None:
        """The CPU time the kernel has counted to the whole sandbox, in ns; None without a
        cgroup."""
        return None if self.cgroup is None else self.cgroup.cpu_ns()

    def memory_killed(self) -> bool:
        """Whether the kernel killed a task of this sandbox for its memory cap."""
        return self.cgroup is not None and self.cgroup.memory_kills() > 0

    def exit_code(self) -> int | None:
        """The host's exit status if it has exited; never waits."""
        return self.proc.poll()

    def processes(self) -> list[int]:
        """The sandbox's processes now, seen from outside (bubblewrap's monitor left out)."""
        return sandbox_processes(self.proc.pid, self.cgroup.pids() if self.cgroup else (),
                                 self.isolated)

    def limits_problem(self, settings: SandboxSettings) -> tuple[str | None, str]:
        """Why the sandbox is not held to the limits of ``settings``, read off its processes'
        ``/proc/PID/limits`` and its cgroup's files (None when it is), and the limits in one
        line."""
        limits = settings.limits
        pids = self.processes()
        problem = limits_problem(pids, limits) or (
            self.cgroup.problem(pids, limits.memory_mb, limits.processes)
            if self.cgroup is not None else None)
        return problem, summary(limits) + (
            f"; cgroup memory {limits.memory_mb} MiB, {limits.processes} tasks"
            if self.cgroup is not None else "")

    # -- its end -------------------------------------------------------------------------
    def wait(self, timeout_s: float) -> None:
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            pass

    def kill(self) -> None:
        """Kill the whole sandbox (bwrap's PID namespace takes every process inside with it)
        and remove its cgroup, with whatever is left in it."""
        if self.proc.returncode is None:  # never signal a pid that was already reaped
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        self.wait(10)
        if self.cgroup is not None:
            self.cgroup.remove()
            self.cgroup = None
