"""Discovery of installed controller plugins from entry-point metadata (nothing is imported)."""

from __future__ import annotations

from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points

from cloudapc.protocol import ENTRY_POINT_GROUP


@dataclass(frozen=True, slots=True)
class PluginEntry:
    """One installed plugin: entry-point name, target and the distribution that ships it."""

    name: str
    value: str
    distribution: str
    version: str
    entry_point: EntryPoint


def installed_plugins() -> list[PluginEntry]:
    """Every entry point in ``cloudapc.controllers``, sorted by name."""
    found = []
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        dist = ep.dist
        found.append(PluginEntry(
            name=ep.name, value=ep.value,
            distribution=dist.metadata["Name"] if dist is not None else "?",
            version=dist.version if dist is not None else "?", entry_point=ep,
        ))
    return sorted(found, key=lambda p: p.name)


class UnknownPlugin(LookupError):
    """No installed plugin has the name asked for."""
