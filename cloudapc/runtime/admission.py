"""Who may run in a competition (docs/trust.md, docs/conformance.md): every requested plugin's
signature against the site's trust store, the conformance kit's hard checks on every version not
yet known to pass, and the stability guard over the admitted loops; and how vendors are hosted
(sandboxed by default, scaled where the scenario says). ``compete``, ``serve`` and ``predict``
admit through it."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

from cloudapc.conformance.guard import Stability, guard_horizon, not_checked
from cloudapc.ledger import Ledger
from cloudapc.market import PluginEntry, SandboxSettings, registry
from cloudapc.market.isolation import isolation
from cloudapc.market.names import shown
from cloudapc.market.signing import Verdict
from cloudapc.market.trust import Admission, TrustStore
from cloudapc.runtime.sessions import Hosting, controller_names
from cloudapc.scenarios import Scenario
from cloudapc.site import LOCAL_PI_NAME


def hosting_for(scenario: Scenario, hosting: Hosting | None = None) -> Hosting:
    """``hosting``, or the default (sandboxed, admitting what the site's trust store verifies),
    scaled when the scenario says so."""
    if hosting is None:
        hosting = Hosting(sandbox=SandboxSettings(
            require_isolation=scenario.site.require_isolation,
            admission=Admission(TrustStore.load())))
    if scenario.scale_for_vendors and not hosting.scale_for_vendors:
        hosting = replace(hosting, scale_for_vendors=True)
    return hosting


@dataclass
class Admitted:
    """Who may run: the controllers ``chosen`` (the local PI first), every requested plugin,
    its signature verdict, the refused ones with their reasons, the conformance outcomes, and
    the stability guard's verdict."""

    chosen: list[str]
    plugins: dict[str, PluginEntry]
    signatures: dict[str, Verdict]
    refused: dict[str, str]
    checked: dict[str, str]
    stability: Stability


def admit_controllers(scenario: Scenario, names: Sequence[str] | None, hosting: Hosting,
                      ledger: Ledger | None = None, conformance: bool = False,
                      announce: Callable[[list[str]], None] | None = None) -> Admitted:
    """Signatures first (a plugin the trust store does not verify is not run); with
    ``conformance`` and sandboxed vendors, the conformance kit's hard checks on every version
    not yet known to pass, then the stability guard, which raises ``SwitchingTooFast`` if the
    handovers would be closer than the slowest admitted loop allows (docs/stability.md).
    Fails closed first: :class:`IsolationUnavailable` where sandboxed vendors (the kit's
    included) could not be isolated and the development flag does not allow it."""
    if not hosting.in_process:
        isolation(hosting.sandbox)
    chosen, signatures, refused = [], {}, {}
    admission = hosting.sandbox.admission
    plugins = {}
    reg = registry(admission.store if admission is not None else None)
    for r in reg.refused:  # by the naming rules, or a name another plugin claims too
        if names is None or r.plugin.name in names:
            refused[refusal_label(r.plugin)] = r.reason
    for name in controller_names(names, reg):
        if name != LOCAL_PI_NAME:
            plugins[name] = reg.get(name)  # RefusedPlugin: asked for by a name it may not have
        if name != LOCAL_PI_NAME and admission is not None:
            verdict = admission.check(plugins[name])
            signatures[name] = verdict
            if not admission.admits(verdict):
                refused[name] = f"{verdict.status}: {verdict.reason}"
                continue
        chosen.append(name)

    checked: dict[str, str] = {}
    stability = not_checked("vendors in process, --in-process" if conformance
                            else "no conformance checks, --skip-conformance")
    if conformance and not hosting.in_process:
        from cloudapc.conformance.admission import admit

        outcomes = admit({n: plugins[n] for n in chosen if n != LOCAL_PI_NAME}, signatures,
                         scenario.plant, ledger, admission, announce, scenario.deadline_s,
                         scaled=hosting.scale_for_vendors, sandbox=hosting.sandbox)
        for name, outcome in outcomes.items():
            checked[name] = outcome.detail
            if not outcome.passed:
                refused[name] = outcome.detail
        chosen = [n for n in chosen if n not in refused]
        # SwitchingTooFast unless handovers are far enough apart for the slowest loop
        stability = guard_horizon(scenario, {n: outcomes[n].loops for n in chosen
                                             if n in outcomes})
    return Admitted(chosen, plugins, signatures, refused, checked, stability)


def refusal_label(plugin: PluginEntry) -> str:
    """How a plugin the registry refuses is shown: its name in ASCII, with its distribution
    (the name may be another's, or the site's)."""
    return f"{shown(plugin.name)} [{plugin.distribution} {plugin.version}]"
