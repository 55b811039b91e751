"""A sandboxed session's sandbox over its life: the processes of its current start and the
channel to them, a log for every start, the limits read off the last one from outside
(:mod:`sandbox.limits`), and the kill that ends a start. One start's processes are a
:class:`~cloudapc.market.sandbox_process.SandboxProcess`; ``sandboxed.py`` speaks the wire
through this."""

from __future__ import annotations

import uuid
from pathlib import Path

from cloudapc.market.channel import Channel
from cloudapc.market.discovery import PluginEntry, store_dirs
from cloudapc.market.isolation import SandboxSettings
from cloudapc.market.sandbox_process import SandboxProcess
from cloudapc.wire import Answer, Failure, Ready, RequestMessage, Welcome
from sandbox.cgroups import SandboxCgroup
from sandbox.isolation import Served


class SandboxLifecycle:
    """The starts of one plugin's sandbox, one running at a time: :meth:`start` brings one up,
    :meth:`kill` ends it."""

    def __init__(self, plugin: PluginEntry, settings: SandboxSettings) -> None:
        #: what the host is told to load, and all it may load
        self.served = Served(plugin.name, plugin.distribution, plugin.version, plugin.home,
                             tuple(str(d) for d in store_dirs()))
        self.settings = settings
        #: the processes of its current start (None when it is not running)
        self.process: SandboxProcess | None = None
        self._channel = Channel()
        self.starts = 0
        #: the limits read off the sandbox's processes at its last start, in one line
        self.limits_seen = ""
        #: the log of the current (or last) start, and of every start so far
        self.log_path: Path | None = None
        self.log_paths: list[str] = []

    # -- its starts and its end -----------------------------------------------------------
    def start(self, isolated: bool) -> None:
        """Start the host (in its own namespaces if ``isolated``) with a log of its own, where
        the settings keep logs; :class:`~cloudapc.market.sandbox_process.StartError` if it
        cannot be started."""
        self.starts += 1
        if self.settings.log_dir is not None:  # one file per sandbox start
            name = self.served.name
            self.log_path = self.settings.log_dir / f"{name}-{uuid.uuid4().hex[:8]}.log"
            self.log_paths.append(str(self.log_path))
        self.process, self._channel = SandboxProcess.start(
            self.served, self.settings, isolated, self.log_path)

    def limits_problem(self) -> str | None:
        """Why the running sandbox is not held to its documented limits (None when it is);
        the limits read are kept in :attr:`limits_seen`."""
        assert self.process is not None
        problem, self.limits_seen = self.process.limits_problem(self.settings)
        return problem

    def kill(self) -> None:
        """Kill the whole sandbox: bwrap's PID namespace takes every process inside with it."""
        if self.process is not None:
            self.process.kill()
            self.process = None
            self._channel.close()

    def wait(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for the host to exit by itself."""
        if self.process is not None:
            self.process.wait(timeout_s)

    # -- what the platform reads of it ----------------------------------------------------
    @property
    def cgroup(self) -> SandboxCgroup | None:
        """The cgroup that counts the running sandbox's CPU time (None: none does)."""
        return self.process.cgroup if self.process is not None else None

    def exit_code(self) -> int | None:
        """The host's exit status if it has exited; never waits."""
        return None if self.process is None else self.process.exit_code()

    def cpu_ns(self) -> int | None:
        """The CPU time the kernel has counted to the whole sandbox so far, in ns; None when
        it is not running or no cgroup counts it."""
        return None if self.process is None else self.process.cpu_ns()

    def memory_killed(self) -> bool:
        """Whether the kernel killed a task of this sandbox for its memory cap."""
        return self.process is not None and self.process.memory_killed()

    # -- the channel ----------------------------------------------------------------------
    def send(self, message: RequestMessage, deadline: float) -> None:
        """Write one frame by ``deadline``: TimeoutError past it; WireError when the pipe is
        broken."""
        self._channel.send(message, deadline)

    def read(self, deadline: float) -> Welcome | Ready | Answer | Failure:
        """One reply frame, or TimeoutError / EOFError / WireError (:meth:`Channel.read`)."""
        return self._channel.read(deadline)

    def unsolicited(self) -> str | None:
        """What the host wrote that no request asked for, described; None when nothing is
        there (:meth:`Channel.unsolicited`)."""
        return self._channel.unsolicited()
