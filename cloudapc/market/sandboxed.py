"""A vendor session whose controller runs in its own sandbox host process, behind the wire.

The platform starts ``python -m sandbox.host`` (inside bwrap where it works, see
:mod:`sandbox.isolation`), speaks the wire protocol over two dedicated pipes, and reads the
host's stdout and stderr (the vendor's prints) into the run's log, truncated. Once it has
started, the platform reads the limits in force in every process of the sandbox and refuses one
looser than documented (:mod:`sandbox.limits`). It waits for an answer only until the tick's
deadline; after any verdict the whole sandbox is killed.

The session is built of two parts: its sandbox's starts, processes and logs
(:mod:`cloudapc.market.lifecycle`), and the request it has on the wire with the wait for its
reply (:mod:`cloudapc.market.inflight`); what it says and judges on the wire is here.
"""

from __future__ import annotations

import time
from importlib.metadata import EntryPoint
from typing import NoReturn

from cloudapc.market.channel import LOG_CAP as LOG_CAP  # re-exported: it was defined here
from cloudapc.market.discovery import PluginEntry
from cloudapc.market.inflight import CORES as CORES  # re-exported: they were defined here
from cloudapc.market.inflight import MIN_LOOK_S as MIN_LOOK_S
from cloudapc.market.inflight import InFlight, Reply
from cloudapc.market.isolation import IsolationUnavailable as IsolationUnavailable
from cloudapc.market.isolation import SandboxSettings, isolation
from cloudapc.market.lifecycle import SandboxLifecycle
from cloudapc.market.sandbox_process import StartError
from cloudapc.market.session import (
    Budget,
    Session,
    SessionError,
    TickResult,
    Verdict,
    check_identity,
    check_move,
)
from cloudapc.market.signing import SigningError
from cloudapc.protocol import ConstraintsUpdate, PlantSpec
from cloudapc.wire import (
    WIRE_VERSION,
    Answer,
    Bye,
    Constraints,
    Failure,
    Hello,
    Init,
    Park,
    Ready,
    RequestMessage,
    Resume,
    Tick,
    Unpark,
    Welcome,
    WireError,
)
from sandbox.host import ECHO


def memory_kill(memory_mb: int) -> str:
    """How a verdict names the limit the kernel killed a sandbox for."""
    return (f"killed by the kernel: the sandbox's memory cap of {memory_mb} MiB (its processes, "
            f"/tmp, /dev/shm and memfds together)")


def echo_plugin() -> PluginEntry:
    """The sandbox host's built-in echo controller, to time the channel alone."""
    return PluginEntry(name=ECHO, value="sandbox.host:Echo", distribution="cloudapc",
                       version="-", entry_point=EntryPoint(ECHO, "sandbox.host:Echo",
                                                           "cloudapc.benchmark"))


class SandboxSession(Session):
    """One plugin in one sandbox host; :meth:`stop` kills it, :meth:`start` brings a new one."""

    def __init__(self, plugin: PluginEntry, n_u: int, settings: SandboxSettings) -> None:
        self.name = plugin.name
        self.plugin = plugin
        #: its processes, start after start, and the channel to them
        self.sandbox = SandboxLifecycle(plugin, settings)
        self.n_u = n_u
        self.settings = settings
        self.isolation = isolation(settings)  # refuses here, before anything is started
        self.isolated = self.isolation.namespaces
        self.hosting = self.isolation.hosting
        #: the request on the wire, and a verdict due instead of its reply
        self._flight = InFlight()
        #: the oracle's copy (docs/oracle.md): "" none, "kept" parked, "running" on the wire,
        #: "broken" the wire lost in the middle of it (only stopping the sandbox ends that)
        self._copy = ""

    @property
    def log_paths(self) -> list[str]:
        """The log of every start so far, for the run's record."""
        return self.sandbox.log_paths

    @property
    def limits_seen(self) -> str:
        """The limits read off the sandbox's processes at its last start, in one line."""
        return self.sandbox.limits_seen

    # -- life cycle -----------------------------------------------------------------------
    def launch(self, spec: PlantSpec) -> None:
        """Start the host and send it the plant spec; :meth:`wait_ready` finishes the start.
        The plugin's signature is checked again first, at every start."""
        if self.settings.admission is not None:
            try:
                self.settings.admission.require(self.plugin)
            except SigningError as exc:
                raise SessionError(str(exc)) from None
        self._flight.clear()
        try:
            self.sandbox.start(self.isolated)
        except StartError as exc:
            raise SessionError(f"plugin {self.name!r}: {exc}") from None
        self._spec = spec
        try:
            self._send(Hello())
        except (TimeoutError, WireError) as exc:
            self._fail("start", exc)

    def wait_ready(self) -> None:
        """Finish the start: exactly one Welcome, then (after Init) exactly one Ready. Anything
        else the host writes meanwhile is refused, in one line, like a failed start."""
        deadline = time.monotonic() + self.settings.start_timeout_s
        welcome = self._expect(deadline, "start")
        if not isinstance(welcome, Welcome):
            self._fail_start(welcome, "its Welcome")
        if welcome.wire_version != WIRE_VERSION:
            self.stop()
            raise SessionError(f"plugin {self.name!r}: its host speaks wire version "
                               f"{welcome.wire_version}, the platform {WIRE_VERSION}")
        try:
            if welcome.plugin != self.name:  # a plugin that wrote its own Welcome, posing
                raise SessionError(f"plugin {self.name!r}: its sandbox answered as "
                                   f"{welcome.plugin!r:.40}; the platform names the plugin, "
                                   f"not the plugin itself")
            if self.name != ECHO:  # the built-in echo controller, for benchmarks
                check_identity(self.name, welcome.info)
        except SessionError:
            self.stop()
            raise
        self._refuse_stray("after its Welcome")  # judged after what the Welcome says
        self.info = welcome.info
        try:
            self._send(Init(spec=self._spec), deadline)
        except (TimeoutError, WireError) as exc:
            self._fail("init", exc)
        ready = self._expect(deadline, "init")
        if not isinstance(ready, Ready):
            self._fail_start(ready, "its Ready")
        self._refuse_stray("after its Ready")
        self._check_limits()

    def _check_limits(self) -> None:
        """Read the limits in force in every process of the sandbox, and its cgroup's, from
        outside; a sandbox not held to the documented ones is stopped and refused, naming the
        first that does not hold (a ``crash`` where the runtime records it)."""
        problem = self.sandbox.limits_problem()
        if problem is not None:
            self.stop()
            raise SessionError(f"plugin {self.name!r}: crash: its sandbox is not held to its "
                               f"limits: {problem}")

    def start(self, spec: PlantSpec) -> None:
        self.launch(spec)
        self.wait_ready()

    def _fail_start(self, reply: object, expected: str) -> NoReturn:
        self.stop()
        why = reply.message if isinstance(reply, Failure) else (
            f"a frame the platform did not ask for at start, in place of {expected}: "
            f"{reply!r:.100}")
        raise SessionError(f"plugin {self.name!r}: {why}")

    def _refuse_stray(self, where: str) -> None:
        stray = self._stray(f"at start, {where}")
        if stray is not None:
            self.stop()
            raise SessionError(f"plugin {self.name!r}: {stray}")

    def _fail(self, what: str, exc: BaseException) -> NoReturn:
        """Stop the sandbox and say, in one line, how it failed at ``what``."""
        code = self._exit_code()
        killed = self._killed_for_memory()
        self.stop()
        raise SessionError(f"plugin {self.name!r}: its sandbox failed at {what} ({exc}"
                           f"{f', exit status {code}' if code is not None else ''}){killed}; "
                           f"see {self.sandbox.log_path or 'its log'}") from None

    def _expect(self, deadline: float, what: str) -> Reply:
        try:
            return self.sandbox.read(deadline)
        except TimeoutError:
            self.stop()
            raise SessionError(f"plugin {self.name!r}: no answer to {what} within "
                               f"{self.settings.start_timeout_s:g} s") from None
        except (WireError, EOFError) as exc:
            self._fail(what, exc)

    def stop(self) -> None:
        """Kill the whole sandbox: bwrap's PID namespace takes every process inside with it."""
        self.sandbox.kill()
        self._copy = ""

    def close(self) -> None:
        if self.sandbox.process is not None and self.sandbox.exit_code() is None:
            try:
                self._send(Bye(), time.monotonic() + 0.1)
                self.sandbox.wait(2)
            except (TimeoutError, WireError):
                pass
        self.stop()

    def _exit_code(self) -> int | None:
        """The host's exit status if it has exited; never waits."""
        return self.sandbox.exit_code()

    def cpu_ns(self) -> int | None:
        """The CPU time the kernel has counted to the whole sandbox so far, in ns; None when
        it is not running or no cgroup counts it."""
        return self.sandbox.cpu_ns()

    # -- the channel ----------------------------------------------------------------------
    def _send(self, message: RequestMessage,
              deadline: float | None = None) -> None:
        """Write one frame, by ``deadline`` (the start timeout from now by default):
        TimeoutError past it; WireError when the pipe is broken."""
        self.sandbox.send(message, deadline if deadline is not None else (
            time.monotonic() + self.settings.start_timeout_s))

    def _stray(self, where: str) -> str | None:
        """A frame the platform did not ask for (``where``: before which request), or None."""
        found = self.sandbox.unsolicited()
        return None if found is None else f"a frame the platform did not ask for, {where}: {found}"

    def _await(self, budget: Budget) -> tuple[Reply, int | None]:
        """The reply to the request sent last, and the CPU time the sandbox spent since, judged
        against ``budget`` (:meth:`InFlight.wait`)."""
        return self._flight.wait(self.sandbox.read, self.sandbox.cgroup, budget)

    def memory_killed(self) -> bool:
        """Whether the kernel killed a task of this sandbox for its memory cap."""
        return self.sandbox.memory_killed()

    def _killed_for_memory(self) -> str:
        """``, killed by the kernel: <the cap>`` when the kernel killed for the memory cap."""
        return f", {memory_kill(self.settings.limits.memory_mb)}" if self.memory_killed() else ""

    def _gone(self) -> str:
        """Why the sandbox's channel closed, for a ``crash`` verdict."""
        code = self._exit_code()
        return (f"the sandbox exited{f' (status {code})' if code is not None else ''}"
                f"{self._killed_for_memory()}")

    # -- per sample -----------------------------------------------------------------------
    def submit(self, tick: Tick, budget: Budget) -> None:
        flight = self._flight
        flight.tick(tick, budget)
        if flight.due is not None:  # a verdict is due already (a stray before an update)
            return
        if self.sandbox.process is None:
            flight.fault("crash", "the sandbox is not running")
            return
        stray = self._stray(f"before tick {tick.k}")
        if stray is not None:  # the host owes nothing now: never the answer to this tick
            flight.fault("protocol", stray)
            return
        sent_at = flight.sent(self.sandbox.cpu_ns)
        try:
            self._send(tick, sent_at + budget.wall_s)
        except TimeoutError:
            flight.fault("timeout", "the host stopped reading its ticks")
        except WireError as exc:
            flight.fault("crash", f"the sandbox is gone ({exc}){self._killed_for_memory()}")

    def collect(self) -> TickResult:
        flight = self._flight
        if flight.due is not None:
            return self._lost(*flight.due)
        try:
            reply, cpu_ns = self._await(flight.budget)
        except TimeoutError as exc:
            return self._lost("timeout", str(exc) or "no answer by the deadline")
        except EOFError:
            return self._lost("crash", self._gone())
        except WireError as exc:
            return self._lost("protocol", str(exc))
        # bytes read past the answer are left for the next request to find: they precede it
        if isinstance(reply, Failure) and self._copy == "running":  # the copy ended; the host
            self._copy = ""                                          # is back and says how
            return self._verdict("crash", f"its copy for the oracle: {reply.message}")
        if not isinstance(reply, Answer):
            return self._verdict("protocol", f"a frame the platform did not ask for, in place "
                                             f"of the answer to tick {flight.k}: {reply!r:.120}")
        if reply.k != flight.k:
            early = " (a tick not yet sent)" if reply.k > flight.k else ""
            return self._verdict("protocol", f"expected the answer to tick {flight.k}, got one "
                                             f"to tick {reply.k}{early}: {reply!r:.120}")
        if reply.error is not None:
            kind: Verdict = "protocol" if "protocol:" in reply.error else "crash"
            return self._verdict(kind, reply.error)
        want_shadow, want_u = flight.wants
        if (reply.shadow_u is None) == want_shadow or (reply.u is None) == want_u:
            return self._verdict("protocol", "the answer lacks a move the tick asked for, or "
                                             "holds one it did not")
        shadow = u = None
        if reply.shadow_u is not None:
            shadow, v, detail = check_move(list(reply.shadow_u), self.n_u, "shadow_step")
            if v is not None:
                return self._verdict(v, detail)
        if reply.u is not None:
            u, v, detail = check_move(list(reply.u), self.n_u, "step")
            if v is not None:
                return self._verdict(v, detail)
        return TickResult(shadow, u, cpu_ns=cpu_ns)

    def _lost(self, verdict: Verdict, detail: str) -> TickResult:
        """A verdict that leaves the wire in an unknown state: a copy running is broken."""
        if self._copy == "running":
            self._copy = "broken"
        return self._verdict(verdict, detail)

    def _verdict(self, verdict: Verdict, detail: str) -> TickResult:
        """A verdict; the runtime stops the sandbox after it has collected every answer, so
        that killing this one never delays the others."""
        return TickResult(None, None, verdict, detail[:500])

    def constraints(self, update: ConstraintsUpdate, budget: Budget) -> str | None:
        """New limits, within the same budget as a tick: None, or why they failed (the
        controller refused them, or the sandbox died). A frame the platform did not ask for,
        before the update or in place of its reply, is judged as at a tick: the session's next
        collected result is its ``protocol`` verdict."""
        if self.sandbox.process is None:
            return "constraints: the sandbox is not running"
        if self._flight.due is not None:
            return None
        stray = self._stray("before the constraints update")
        if stray is not None:
            self._flight.fault("protocol", stray)
            return None
        sent_at = self._flight.sent(self.sandbox.cpu_ns)
        try:
            self._send(Constraints(update=update), sent_at + budget.wall_s)
            reply, _ = self._await(budget)
        except EOFError:
            fault = f"constraints: {self._gone()}"
            self.stop()
            return fault
        except (TimeoutError, WireError, OSError) as exc:
            fault = f"constraints: {exc.__class__.__name__}: {exc}{self._killed_for_memory()}"
            self.stop()
            return fault
        if isinstance(reply, Failure):
            return f"constraints: {reply.message}"
        if not isinstance(reply, Ready):
            self._flight.fault("protocol", f"a frame the platform did not ask for, in place of "
                                           f"the reply to the constraints update: {reply!r:.120}")
        return None

    # -- the oracle's copy (docs/oracle.md) ------------------------------------------------
    def park(self, budget: Budget) -> str | None:
        """The host forks a copy of the controller as it is now (in the same sandbox)."""
        why = self._copy_request(Park(), "keeping a copy", budget)
        self._copy = "kept" if why is None else ""
        return why

    def unpark(self, budget: Budget) -> str | None:
        if self._copy != "kept":
            return "no copy kept"
        why = self._copy_request(Unpark(), "starting its copy", budget)
        self._copy = "running" if why is None else ""
        return why

    def resume(self, budget: Budget) -> str | None:
        if self._copy == "":  # none ran, or it ended already and the host said so
            return None
        if self._copy == "broken":
            self.stop()
            return "it broke the wire (no whole answer to a tick); the sandbox was stopped"
        why = self._copy_request(Resume(), "ending its copy", budget)
        self._copy = ""  # a Failure is the host's, back and untouched: only the copy failed
        return why if self.sandbox.process is None or self._flight.due is not None else None

    def _copy_request(self, message: Park | Unpark | Resume, what: str, budget: Budget
                      ) -> str | None:
        """Send one request about the copy and read its ``Ready`` within the tick's wall-clock
        backstop: None, or why not. A reply other than ``Ready`` or ``Failure`` is a frame the
        platform did not ask for (the next tick's ``protocol`` verdict); no reply stops the
        sandbox."""
        if self.sandbox.process is None or self._flight.due is not None:
            return ("the sandbox is not running" if self.sandbox.process is None
                    else "a verdict is due")
        stray = self._stray(f"before {what}")
        if stray is not None:
            self._flight.fault("protocol", stray)
            return stray
        deadline = time.monotonic() + budget.wall_s
        try:
            self._send(message, deadline)
            reply = self.sandbox.read(deadline)
        except (TimeoutError, EOFError, WireError) as exc:
            self.stop()
            return f"{what}: {type(exc).__name__} {exc}".rstrip() + "; the sandbox was stopped"
        if isinstance(reply, Failure):
            return f"{what}: {reply.message}"
        if not isinstance(reply, Ready):
            stray = f"a frame the platform did not ask for, in place of the reply to {what}: "
            self._flight.fault("protocol", f"{stray}{reply!r:.120}")
            return stray
        return None
