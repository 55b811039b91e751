"""Vendor sessions: one controller each, ticked once per sample, every failure a typed verdict.

A session is submitted a :class:`~cloudapc.wire.Tick` and then collected; between the two the
runtime submits every other session, so that sandboxed vendors compute at the same time. Every
answer is checked here: an exception is a ``crash``, an answer that is not numbers a
``protocol`` verdict, the wrong length ``shape``, a NaN or infinity ``non-finite``; a sandbox
adds ``timeout`` and its own ``crash`` and ``protocol`` cases. Verdicts never raise.
"""

from __future__ import annotations

import copy
import math
import sys
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from cloudapc.market.discovery import PluginEntry
from cloudapc.market.names import shown
from cloudapc.protocol import (
    PROTOCOL_VERSION,
    ConstraintsUpdate,
    Controller,
    ControllerInfo,
    Observation,
    PlantSpec,
)
from cloudapc.wire import Tick
from sandbox.host import LoadError, load_entry_point

Verdict = Literal["timeout", "crash", "protocol", "non-finite", "shape"]


class SessionError(RuntimeError):
    """A plugin that cannot be started; the message names the plugin and what went wrong."""


@dataclass(frozen=True, slots=True)
class TickResult:
    """What one tick gave: the shadow move, the real move (when stepping), or a verdict.
    ``cpu_ns``: the CPU time the kernel counted to the whole sandbox for it (None in process,
    or where no cgroup counts it)."""

    shadow_u: list[float] | None
    u: list[float] | None
    verdict: Verdict | None = None
    detail: str = ""
    cpu_ns: int | None = None


@dataclass(frozen=True, slots=True)
class Budget:
    """What one tick (or a constraints update) may cost a vendor (docs/sandbox.md).

    ``cpu_s``: the CPU time the kernel counts to the vendor's whole sandbox from the tick's
    write to its answer. It is the budget where the plant is simulated, which runs as fast as
    it can: there the wall clock would measure the machine's load, not the vendor. None where the
    plant runs in real time, and the wall clock is the deadline.
    ``wall_s``: the wall clock from the tick's write: in simulated time the backstop, far above
    any honest tick, that still ends a sleep or a deadlock within the sample; in real time the
    deadline itself.
    """

    cpu_s: float | None
    wall_s: float

    def __post_init__(self) -> None:
        if not self.wall_s > 0 or (self.cpu_s is not None and not self.cpu_s > 0):
            raise ValueError(f"a tick budget must be positive, got {self}")

    @classmethod
    def simulated(cls, cpu_s: float, backstop_s: float) -> Budget:
        return cls(cpu_s, max(backstop_s, cpu_s))

    @classmethod
    def real_time(cls, deadline_s: float) -> Budget:
        return cls(None, deadline_s)

    def describe(self) -> str:
        if self.cpu_s is None:
            return f"{1e3 * self.wall_s:g} ms wall-clock deadline"
        return (f"{1e3 * self.cpu_s:g} ms of CPU time, {1e3 * self.wall_s:g} ms wall-clock "
                f"backstop")


def describe(exc: BaseException) -> str:
    """``Type: message`` of an exception, even one whose ``__str__`` raises."""
    try:
        text = str(exc)[:300]
    except Exception:
        text = "<unprintable>"
    return f"{type(exc).__name__}: {text}"


def check_move(raw: object, n_u: int, verb: str) -> tuple[list[float] | None, Verdict | None, str]:
    """A controller's answer as a move, or the verdict on it. Never raises."""
    try:
        if type(raw) is tuple or type(raw) is list:  # the usual answer: skip the ABC checks
            u = [float(v) for v in raw]  # type: ignore[union-attr]
        elif isinstance(raw, str | bytes | bytearray) or (
                not isinstance(raw, Sequence) and not hasattr(raw, "tolist")):
            return None, "protocol", f"{verb} returned {type(raw).__name__}, not numbers"
        else:
            u = [float(v) for v in (raw.tolist() if hasattr(raw, "tolist") else raw)]  # type: ignore[union-attr]
    except Exception:  # whatever a hostile answer raises on inspection is its fault
        return None, "protocol", f"{verb} returned something other than numbers"
    if len(u) != n_u:
        return None, "shape", f"{verb} returned {len(u)} values, the plant has {n_u} inputs"
    if not all(math.isfinite(v) for v in u):
        return None, "non-finite", f"{verb} returned a non-finite move"
    return u, None, ""


def check_info(name: str, controller: object) -> ControllerInfo:
    info = getattr(type(controller), "info", None)
    if not isinstance(info, ControllerInfo):
        raise SessionError(f"controller {name!r} has no ControllerInfo in its `info`")
    check_version(name, info.protocol_version)
    return info


def check_identity(name: str, info: ControllerInfo) -> None:
    """A plugin's own word about itself, held against what the platform knows: it speaks the
    platform's protocol, and its ``ControllerInfo.name`` is its entry point's name (who its
    vendor is comes from the key that signed it, never from ``info.vendor``)."""
    check_version(name, info.protocol_version)
    if info.name != name:
        raise SessionError(f"plugin {name!r} calls itself {shown(info.name)!r:.40} in its "
                           f"ControllerInfo: a plugin's name is its entry point's; use one "
                           f"name for both")


def check_version(name: str, version: str) -> None:
    if version.split(".")[0] != PROTOCOL_VERSION.split(".")[0]:
        raise SessionError(f"controller {name!r} speaks protocol {version}, the platform "
                           f"{PROTOCOL_VERSION}")


def load_controller(plugin: PluginEntry) -> Controller:
    """Import a plugin's module through pluggy and ask it for a controller (in process: the
    ``--in-process`` debug mode only; the platform otherwise never imports vendor code). The
    same loader the sandbox host uses, with the same checks and messages."""
    if plugin.home is not None and plugin.home not in sys.path:
        # its folder in the store, after the platform's own; and no bytecode written there
        # from now on in this process: the store stays file for file as signed (docs/trust.md)
        sys.dont_write_bytecode = True
        sys.path.append(plugin.home)
    try:
        return load_entry_point(plugin.entry_point, plugin.name)
    except LoadError as exc:
        raise SessionError(f"{exc} ({plugin.distribution} {plugin.version})") from None


class Session(ABC):
    """One controller of a run, however it is hosted."""

    name: str
    info: ControllerInfo
    n_u: int
    #: how the controller runs: "site" (trusted, in process), "in-process" (debug), "sandboxed"
    hosting: str

    @abstractmethod
    def start(self, spec: PlantSpec) -> None:
        """Make the controller ready for ``spec``; :class:`SessionError` if it cannot be."""

    @abstractmethod
    def submit(self, tick: Tick, budget: Budget) -> None:
        """Hand the controller a tick it may spend ``budget`` on; may return before the answer
        is ready."""

    @abstractmethod
    def collect(self) -> TickResult:
        """The answer to the last tick, or a ``timeout`` once it has spent its budget."""

    @abstractmethod
    def constraints(self, update: ConstraintsUpdate, budget: Budget) -> str | None:
        """Pass new limits on, within ``budget``; a fault string if that failed."""

    def stop(self) -> None:  # noqa: B027 - nothing to stop in process
        """Kill whatever runs the controller (after a verdict); :meth:`start` brings it back."""

    # -- the oracle's copy (simulation only, docs/oracle.md) -------------------------------
    def park(self, budget: Budget) -> str | None:
        """Keep a copy of the controller as it is now, replacing any kept before: None, or
        why there is none."""
        return "this session keeps no copy of its controller"

    def unpark(self, budget: Budget) -> str | None:
        """Send the ticks and updates from now on to the copy kept at the last :meth:`park`,
        until :meth:`resume`: None, or why they cannot be (nothing changes then)."""
        return "this session keeps no copy of its controller"

    def resume(self, budget: Budget) -> str | None:
        """End the copy: the live controller, untouched by it, gets the ticks again. None, or
        why the live controller was lost (the session is stopped then)."""
        return None

    def close(self) -> None:  # noqa: B027
        """End the session for good."""


class InProcessSession(Session):
    """A controller called directly: the site's local PI, or a vendor under ``--in-process``.

    Nothing is isolated and no deadline can be enforced; the answer is computed in
    :meth:`submit`. ``make`` is a controller class, an installed plugin, or an instance.
    """

    def __init__(self, name: str, make: type[Controller] | PluginEntry | Controller, n_u: int,
                 hosting: str = "in-process") -> None:
        self.name = name
        self.n_u = n_u
        self.hosting = hosting
        self._make = make
        self.controller = self._new()
        self._fresh = True
        self.info = check_info(name, self.controller)
        if isinstance(make, PluginEntry):  # a vendor's: its name is the platform's to give
            check_identity(name, self.info)
        self._result = TickResult(None, None, "protocol", "no tick submitted")
        self._kept: Controller | None = None  # the oracle's copy, and the live one meanwhile
        self._live: Controller | None = None

    def _new(self) -> Controller:
        """A fresh controller; an instance handed in (tests, debugging) is reused as it is."""
        if isinstance(self._make, PluginEntry):
            return load_controller(self._make)
        if isinstance(self._make, Controller):
            return self._make
        return self._make()

    def park(self, budget: Budget) -> str | None:
        """A deep copy: a pure-Python controller (the local PI) copies; one holding solver or
        module handles does not, in process (sandboxed, the host forks it instead)."""
        try:
            self._kept = copy.deepcopy(self.controller)
        except Exception as exc:
            self._kept = None
            return (f"cannot be copied in process ({describe(exc)}); a sandboxed controller is "
                    f"copied by forking its host")
        return None

    def unpark(self, budget: Budget) -> str | None:
        if self._kept is None:
            return "no copy kept"
        self._live, self.controller, self._kept = self.controller, self._kept, None
        return None

    def resume(self, budget: Budget) -> str | None:
        if self._live is not None:
            self.controller, self._live = self._live, None
        return None

    def start(self, spec: PlantSpec) -> None:
        try:
            if not self._fresh:
                self.controller = self._new()
            self._fresh = False
            self.controller.init(spec)
        except SessionError:
            raise
        except Exception as exc:
            raise SessionError(f"controller {self.name!r} refused the plant spec: "
                               f"{describe(exc)}") from None

    def stop(self) -> None:
        """The next :meth:`start` makes and initialises a fresh instance."""
        self._fresh = False
        self._kept = self._live = None

    def _call(self, verb: str, obs: Observation, moves: bool
              ) -> tuple[list[float] | None, Verdict | None, str]:
        try:
            raw = getattr(self.controller, verb)(obs)
        except Exception as exc:
            return None, "crash", f"{verb} raised {describe(exc)}"
        return check_move(raw, self.n_u, verb) if moves else (None, None, "")

    def submit(self, tick: Tick, budget: Budget) -> None:
        """Computed at once: in process no budget can be enforced."""
        shadow_u = u = None
        verdict: Verdict | None = None
        details = []
        if tick.shadow is not None:
            shadow_u, verdict, detail = self._call("shadow_step", tick.shadow, moves=True)
            if verdict:
                details.append(detail)
        if tick.mode == "observe":
            _, v, detail = self._call("observe", tick.real, moves=False)
        else:
            v, detail = None, ""
            if tick.mode == "handover":
                _, v, detail = self._call("handover", tick.real, moves=False)
            if v is None:
                u, v, detail = self._call("step", tick.real, moves=True)
        if v:
            verdict = verdict or v
            details.append(detail)
        self._result = TickResult(shadow_u, u, verdict, "; ".join(details))

    def collect(self) -> TickResult:
        return self._result

    def constraints(self, update: ConstraintsUpdate, budget: Budget) -> str | None:
        try:
            self.controller.constraints(update)
        except Exception as exc:
            return f"constraints raised {describe(exc)}"
        return None
