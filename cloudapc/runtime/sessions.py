"""Starting the controllers' sessions for a run: the local PI in process, vendors sandboxed (or,
for debugging, in process), scaled when the site says so (docs/scaling.md)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from cloudapc.market import (
    Budget,
    InProcessSession,
    PluginEntry,
    Registry,
    SandboxSession,
    SandboxSettings,
    Session,
    SessionError,
    registry,
)
from cloudapc.market.scaling import ScaledInProcessSession, ScaledSandboxSession, VendorScaling
from cloudapc.market.signing import SigningError
from cloudapc.model.spec import plant_spec
from cloudapc.protocol import PlantSpec
from cloudapc.scenarios import Scenario
from cloudapc.site import LOCAL_PI_NAME, LocalPI


def scenario_spec(scenario: Scenario, gains: Mapping[str, float] | None = None) -> PlantSpec:
    """The plant spec handed to every vendor for this scenario: of the nominal model, or of
    the model calibrated to ``gains`` (input name: gain; docs/calibration.md)."""
    return plant_spec(scenario.model, scenario.W_e, scenario.W_u, gains=gains)


def tick_budget(scenario: Scenario) -> Budget:
    """What one tick may cost a vendor in a simulated run: the site's deadline in CPU time,
    with the wall-clock backstop (docs/sandbox.md)."""
    return Budget.simulated(scenario.deadline_s, scenario.backstop_s)


def controller_names(requested: Sequence[str] | None = None,
                     plugins: Registry | None = None) -> list[str]:
    """The local PI first, then the requested plugins (by default every installed one the
    platform may run: ``plugins``, or the site's registry)."""
    names = (plugins or registry()).names() if requested is None else list(requested)
    return [LOCAL_PI_NAME] + [n for n in dict.fromkeys(names) if n != LOCAL_PI_NAME]


@dataclass(frozen=True)
class Hosting:
    """How vendor plugins run: sandboxed (the default), or in process for debugging.
    ``scale_for_vendors``: vendors see the spec and every message in scaled units
    (docs/scaling.md); ``compete`` sets it from the scenario."""

    in_process: bool = False
    sandbox: SandboxSettings = field(default_factory=SandboxSettings)
    scale_for_vendors: bool = False


def open_sessions(
    names: Sequence[str], spec: PlantSpec, hosting: Hosting | None = None
) -> list[Session]:
    """Started sessions, the local PI first. Sandboxes start side by side."""
    return open_session_groups([names], spec, hosting)[0]


def open_session_groups(
    groups: Sequence[Sequence[str]], spec: PlantSpec, hosting: Hosting | None = None,
    failed: dict[str, str] | None = None, plugins: Mapping[str, PluginEntry] | None = None,
) -> list[list[Session]]:
    """Started sessions for several runs at once: every sandbox starts before any is waited
    for, so their start-ups (mostly Python imports) overlap. With ``failed`` given, a sandbox
    that fails to start is left out of its group and its reason kept there, so that one broken
    plugin cannot stop the others; without it the failure is raised. ``plugins``: what each
    name means, as admission resolved it (default: the registry under the hosting's trust
    store)."""
    hosting = hosting or Hosting()
    if plugins is None:
        admission = hosting.sandbox.admission
        plugins = _Lookup(registry(admission.store if admission is not None else None))
    n_u = len(spec.inputs)
    scaling = VendorScaling.of(spec) if hosting.scale_for_vendors else None  # never the PI's
    made: list[list[Session]] = []
    try:
        for names in groups:
            group: list[Session] = []
            made.append(group)
            for name in controller_names(names):
                if name == LOCAL_PI_NAME:
                    group.append(InProcessSession(name, LocalPI, n_u, hosting="site"))
                elif hosting.in_process:
                    if hosting.sandbox.require_isolation:
                        raise SessionError(f"require_isolation is set: plugin {name!r} may "
                                           f"not run in process")
                    plugin = plugins[name]
                    if hosting.sandbox.admission is not None:  # before anything is imported
                        try:
                            hosting.sandbox.admission.require(plugin)
                        except SigningError as exc:
                            raise SessionError(str(exc)) from None
                    group.append(InProcessSession(name, plugin, n_u) if scaling is None else
                                 ScaledInProcessSession(scaling, name, plugin, n_u))
                elif scaling is not None:
                    group.append(ScaledSandboxSession(scaling, plugins[name], n_u,
                                                      hosting.sandbox))
                else:
                    group.append(SandboxSession(plugins[name], n_u, hosting.sandbox))
        broken: set[int] = set()

        def guarded(s: Session, step: Callable[[], None]) -> None:
            try:
                step()
            except SessionError as exc:
                if failed is None:
                    raise
                s.close()
                failed.setdefault(s.name, str(exc))
                broken.add(id(s))

        every = [s for group in made for s in group]
        for s in every:
            if isinstance(s, SandboxSession):
                guarded(s, lambda s=s: s.launch(spec))  # type: ignore[misc]
            else:
                s.start(spec)
        for s in every:
            if isinstance(s, SandboxSession) and id(s) not in broken:
                guarded(s, s.wait_ready)
        made = [[s for s in group if id(s) not in broken] for group in made]
    except BaseException:
        for group in made:
            close_sessions(group)
        raise
    return made


class _Lookup(Mapping[str, PluginEntry]):
    """A registry read as a mapping: an unknown or refused name raises its own error."""

    def __init__(self, reg: Registry) -> None:
        self._reg = reg

    def __getitem__(self, name: str) -> PluginEntry:
        return self._reg.get(name)

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter(self._reg.plugins)

    def __len__(self) -> int:
        return len(self._reg.plugins)


def close_sessions(sessions: Sequence[Session]) -> None:
    for s in sessions:
        s.close()
