"""Whether vendors can be isolated on this machine, and the settings every sandbox starts with.

Fail closed: :func:`isolation` refuses, in one line, where bubblewrap cannot run and the
development flag does not allow it (docs/sandbox.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from cloudapc.market.session import SessionError
from cloudapc.market.trust import Admission
from sandbox.cgroups import machine_plan
from sandbox.isolation import bwrap
from sandbox.limits import Limits, LimitsUnavailable, prlimit_command


class IsolationUnavailable(SessionError):
    """Vendors cannot be isolated here (no usable bubblewrap) and the development flag
    ``--allow-unisolated`` is not given, or the site's ``require_isolation`` forbids it."""


@dataclass(frozen=True)
class SandboxSettings:
    """``admission``: the signature check made before every start (None: no check, for tests
    that build sessions by hand). ``allow_unisolated``: DEVELOPMENT only, run vendors without
    bubblewrap (marked); ``require_isolation`` (a site's setting) refuses that flag."""

    limits: Limits = field(default_factory=Limits)
    require_isolation: bool = False
    allow_unisolated: bool = False
    log_dir: Path | None = None
    start_timeout_s: float = 60.0
    admission: Admission | None = None


@dataclass(frozen=True)
class Isolation:
    """What holds around every sandbox on this machine: bubblewrap's namespaces, and which of
    the cgroup controls (:data:`sandbox.cgroups.CONTROLS`) the machine lets the platform use."""

    namespaces: bool
    cgroup: str  # "v1", "v2", or "" for none
    missing: tuple[str, ...]
    allow_unisolated: bool = False

    @property
    def hosting(self) -> str:
        """``sandboxed`` when everything holds; ``unisolated`` without bubblewrap (development
        only); ``rlimits-only`` when a cgroup control is missing."""
        return ("unisolated" if not self.namespaces else
                "rlimits-only" if self.missing else "sandboxed")

    @property
    def cpu_budget(self) -> bool:
        """Whether the tick budget is the kernel's count of CPU time (else the wall clock)."""
        return "cpu-time" not in self.missing

    def warnings(self) -> list[str]:
        """One line for each thing that does not hold, to show at the start of a run."""
        out = []
        if not self.namespaces:
            out.append("UNISOLATED (--allow-unisolated, development only): bubblewrap cannot "
                       "run here, so vendor plugins can reach the network and this user's "
                       "files")
        if not self.cpu_budget:
            out.append("NO CGROUP: the machine lets the platform make no cgroup, so a tick's "
                       "budget is the wall clock (figures may depend on the machine's load) and "
                       "only per-process rlimits bind a sandbox")
        elif self.missing:
            out.append(f"PARTIAL CGROUP: no {', '.join(self.missing)} control for the "
                       f"sandboxes here (docs/sandbox.md); per-process rlimits stand in")
        return out

    def as_json(self) -> dict[str, object]:
        return {"hosting": self.hosting, "namespaces": self.namespaces,
                "cgroup": self.cgroup or None, "missing": list(self.missing),
                "budget": "cpu-time" if self.cpu_budget else "wall-clock",
                "allow_unisolated": self.allow_unisolated}


NO_BWRAP = ("bubblewrap (bwrap) cannot run here, so no vendor plugin is run: install it "
            "(`apt-get install bubblewrap`), or pass --allow-unisolated (development only)")


def isolation(settings: SandboxSettings) -> Isolation:
    """The isolation vendors get here; :class:`IsolationUnavailable`, in one line, where they
    cannot be isolated and that is not allowed, or where their limits cannot be set from
    outside (no ``prlimit``: no flag allows that). Fail closed: nothing vendor-supplied runs
    without bubblewrap unless the development flag says so."""
    try:
        prlimit_command(settings.limits)
    except LimitsUnavailable as exc:
        raise IsolationUnavailable(str(exc)) from None
    plan = machine_plan()
    found = Isolation(bwrap() is not None, plan.version, plan.missing,
                      settings.allow_unisolated)
    if not found.namespaces:
        if settings.require_isolation and settings.allow_unisolated:
            raise IsolationUnavailable("the site sets require_isolation, which refuses "
                                       "--allow-unisolated: " + NO_BWRAP.split(", so")[0])
        if not settings.allow_unisolated:
            raise IsolationUnavailable(NO_BWRAP)
    return found
