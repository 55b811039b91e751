"""Which installed plugin a name means: the names a plugin may take, and who gets a name that two
distributions claim.

A plugin's name is its entry point's, and it is what the site, the ledger and the ratings call
it, so a vendor must not be able to pick one that reads as another's. The rules:

- **Named by the rules** of :mod:`cloudapc.market.names`: ASCII, not the site's, and two
  plugins whose names read alike claim one name.
- **From the store**: a competition runs only plugins installed into the site's plugin store
  (``cloudapc-market install``); one installed into the platform's own environment (a plain
  ``pip install``) is refused, its ``.pth`` files, scripts and files outside its package named.
  The conformance kit also takes the environment's, where a vendor develops its plugin.
- **No denial by name**: of the plugins that claim one name, the one whose signature the trust
  store verifies runs and the others are refused (an unverified distribution can never displace a
  verified one); two verified ones are both refused, and so are two unverified ones: the site
  removes one.

Nothing is imported: discovery reads entry-point metadata, the signature check reads files.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from cloudapc.market.discovery import PluginEntry, UnknownPlugin, installed_plugins
from cloudapc.market.names import name_problem, skeleton
from cloudapc.market.trust import TrustStore, check_plugin


class RefusedPlugin(UnknownPlugin):
    """The plugin asked for by name is installed, but the platform will not run it."""


@dataclass(frozen=True)
class Refusal:
    plugin: PluginEntry
    reason: str


@dataclass
class Registry:
    """The installed plugins the platform may run, by name, and the ones it refuses."""

    plugins: dict[str, PluginEntry] = field(default_factory=dict)
    refused: list[Refusal] = field(default_factory=list)

    def get(self, name: str) -> PluginEntry:
        """The plugin called ``name``; :class:`RefusedPlugin` or :class:`UnknownPlugin`."""
        if name in self.plugins:
            return self.plugins[name]
        why = [r.reason for r in self.refused if r.plugin.name == name]
        if why:
            raise RefusedPlugin(f"plugin {name!r} is refused: {why[0]}")
        known = ", ".join(self.plugins) or "none"
        raise UnknownPlugin(f"no controller plugin named {name!r} is installed (installed: "
                            f"{known}); install its wheel with `cloudapc-market install`")

    def names(self) -> list[str]:
        return sorted(self.plugins)


def _label(p: PluginEntry) -> str:
    return f"{p.name!r} ({p.distribution} {p.version})"


def outside_files(p: PluginEntry) -> list[str]:
    """What a plugin's distribution installed besides its package and its metadata (from its
    RECORD): ``.pth`` files, scripts, data, other top-level modules."""
    dist = p.entry_point.dist
    if dist is None:
        return []
    package = p.value.split(":")[0].split(".")[0].strip()
    out = []
    for line in (dist.read_text("RECORD") or "").splitlines():
        path = line.split(",", 1)[0]
        top = path.split("/", 1)[0]
        if path and top != package and not top.endswith((".dist-info", "__pycache__")):
            out.append(path)
    return out


def _in_environment(p: PluginEntry) -> str:
    extra = outside_files(p)
    named = f", and it put {', '.join(extra[:3])}{' ...' if len(extra) > 3 else ''} " \
            f"outside its package" if extra else ""
    return (f"{p.distribution} {p.version} is installed in the platform's own environment"
            f"{named}: vendor code may not enter it; `pip uninstall {p.distribution}`, then "
            f"`cloudapc-market install` its wheel")


def build(entries: Iterable[PluginEntry], verified: Callable[[PluginEntry], bool],
          environment: bool = False) -> Registry:
    """Apply the rules of this module to ``entries``; ``verified`` says whether the trust store
    verifies a plugin's signature (asked only where two plugins claim one name);
    ``environment``: take plugins installed in the platform's environment (the kit, in a
    vendor's development environment), else refuse them."""
    reg = Registry()
    claims: dict[str, list[PluginEntry]] = {}
    for p in entries:
        problem = name_problem(p.name)
        if problem is None and p.home is None and not environment:
            problem = _in_environment(p)
        if problem is not None:
            reg.refused.append(Refusal(p, problem))
        else:
            claims.setdefault(skeleton(p.name), []).append(p)
    for group in claims.values():
        if len(group) == 1:
            reg.plugins[group[0].name] = group[0]
            continue
        ok = [p for p in group if verified(p)]
        listed = ", ".join(_label(p) for p in group)
        if len(ok) == 1:
            reg.plugins[ok[0].name] = ok[0]
            reg.refused += [Refusal(p, f"it claims the name of the verified {_label(ok[0])}")
                            for p in group if p is not ok[0]]
        else:
            why = ("verified plugins claim one name" if ok else "plugins claim one name and "
                   "none of them is verified")
            reg.refused += [Refusal(p, f"{len(group)} {why}: {listed}; uninstall all but one")
                            for p in group]
    return reg


def registry(store: TrustStore | None = None, environment: bool = False) -> Registry:
    """The installed plugins under the rules, signatures checked against ``store`` (default the
    site's trust store); ``environment`` as :func:`build`."""
    trust = store or TrustStore.load()
    return build(installed_plugins(), lambda p: check_plugin(p, trust).verdict.ok, environment)


def find_plugin(name: str, store: TrustStore | None = None, environment: bool = False
                ) -> PluginEntry:
    """The installed plugin the platform runs under ``name``: :class:`UnknownPlugin` listing the
    installed ones, :class:`RefusedPlugin` saying why it is not run."""
    return registry(store, environment).get(name)
