"""Discovery of installed controller plugins from entry-point metadata (nothing is imported):
the site's plugin store first (``store.py`` installs into it), then the platform's own
environment, where a vendor's plugin does not belong (``registry.py`` refuses it in a
competition; a vendor's own development environment is where the kit finds it).

Where the store is: ``$CLOUDAPC_STORE`` (folders separated by ``:``; installs go to the first),
else ``$XDG_DATA_HOME/cloudapc/plugins`` (``~/.local/share/cloudapc/plugins``). Each plugin has
a folder of its own there, ``<distribution>-<version>/``, marked by the store.
"""

from __future__ import annotations

import os
import site
import sys
import sysconfig
from dataclasses import dataclass
from importlib.metadata import Distribution, EntryPoint, distributions, entry_points
from pathlib import Path

from packaging.utils import canonicalize_name

from cloudapc.protocol import ENTRY_POINT_GROUP

ENV = "CLOUDAPC_STORE"
MARK = ".cloudapc-store"  # in each of the store's folders: the plugin's distribution, version


@dataclass(frozen=True, slots=True)
class PluginEntry:
    """One installed plugin: entry-point name, target and the distribution that ships it;
    ``home`` is its folder in the store (None: installed in the platform's environment)."""

    name: str
    value: str
    distribution: str
    version: str
    entry_point: EntryPoint
    home: str | None = None


class StoreLocationError(ValueError):
    """A store folder overlaps the platform's own environment; the message says which."""


def store_dirs() -> list[Path]:
    """The store's folders, the first the one installs go to; :class:`StoreLocationError` for
    one that overlaps the platform's environment."""
    if os.environ.get(ENV):
        dirs = [Path(p) for p in os.environ[ENV].split(os.pathsep) if p]
    else:
        base = os.environ.get("XDG_DATA_HOME") or os.path.join(os.path.expanduser("~"),
                                                              ".local", "share")
        dirs = [Path(base) / "cloudapc" / "plugins"]
    for d in dirs:
        check_location(d)
    return dirs


def _install_dirs() -> set[Path]:
    """Where pip installs into the platform's environment, and the standard library."""
    dirs = set(sysconfig.get_paths().values()) | set(site.getsitepackages())
    dirs.add(site.getusersitepackages())
    return {Path(d).resolve() for d in dirs if os.path.isdir(d)}


def _platform_dirs() -> set[Path]:
    """The platform's installation: its prefixes, where its own code is (an editable install's
    source tree too), and every folder it imports from (a plugin's own folder in the store on
    ``sys.path``, as an in-process session puts it, is the store's)."""
    dirs = {sys.prefix, sys.exec_prefix, sys.base_prefix, sys.base_exec_prefix,
            str(Path(__file__).resolve().parents[2])}
    dirs.update(p for p in sys.path if os.path.isabs(p) and os.path.isdir(p)
                and not os.path.isfile(os.path.join(p, MARK)))
    return {Path(d).resolve() for d in dirs}


def check_location(folder: Path) -> None:
    """Refuse a store folder that is or holds a part of the platform's installation, or sits
    where pip installs for the platform: vendor code would be in the platform's environment,
    and a sandbox masking the store would mask the platform with it."""
    here = folder.expanduser().resolve()
    install = _install_dirs()
    for p in sorted(install | _platform_dirs()):
        if here == p or p.is_relative_to(here) or (p in install and here.is_relative_to(p)):
            raise StoreLocationError(
                f"the plugin store {folder} overlaps the platform's environment ({p}): give it "
                f"a folder of its own (${ENV}; default ~/.local/share/cloudapc/plugins)")


@dataclass(frozen=True)
class Stored:
    """One plugin distribution in the store, and its folder."""

    folder: Path
    distribution: str
    version: str
    dist: Distribution


def stored(dirs: list[Path] | None = None) -> list[Stored]:
    """Every plugin distribution installed in the store (a folder the store did not make is
    skipped)."""
    out = []
    for root in dirs if dirs is not None else store_dirs():
        if not root.is_dir():
            continue
        for folder in sorted(p for p in root.iterdir() if p.is_dir() and
                             not p.name.startswith(".")):
            try:
                name, version = (folder / MARK).read_text().split()[:2]
                found = [d for d in distributions(path=[str(folder)])
                         if canonicalize_name(d.metadata["Name"] or "") ==
                         canonicalize_name(name) and d.version == version]
            except Exception:  # noqa: BLE001 - metadata no reader takes: not a plugin here
                continue
            if len(found) == 1:
                out.append(Stored(folder, name, version, found[0]))
    return out


def installed_plugins() -> list[PluginEntry]:
    """Every entry point in ``cloudapc.controllers``, the store's and the environment's, sorted
    by name (a distribution in both is the store's)."""
    found = []
    seen = set()
    for s in stored():
        seen.add((canonicalize_name(s.distribution), s.version))
        try:
            eps = [ep for ep in s.dist.entry_points if ep.group == ENTRY_POINT_GROUP]
        except Exception:  # noqa: BLE001 - entry points no reader takes: none is run
            continue
        found += [PluginEntry(ep.name, ep.value, s.distribution, s.version, ep,
                              home=str(s.folder)) for ep in eps]
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        dist = ep.dist
        name = dist.metadata["Name"] if dist is not None else "?"
        version = dist.version if dist is not None else "?"
        if (canonicalize_name(name), version) in seen:
            continue
        found.append(PluginEntry(ep.name, ep.value, name, version, ep))
    return sorted(found, key=lambda p: p.name)


class UnknownPlugin(LookupError):
    """No installed plugin has the name asked for."""
