"""A plugin's requirement closure: the wheels it needs beside it that are not the platform's.

Two walks over the same requirements. When a vendor signs (:func:`resolve`), each requirement
that is not the platform's own (cloudapc and what it requires, :func:`platform_own`) is fetched
as a wheel, from a wheelhouse or an index with pip (``pip download --no-deps``: pip runs no code
of a wheel), and its own requirements after it; the manifest names every one by name, version,
wheel and hashes. When a site installs (:func:`signed_needs`), the walk takes the signed closure
for its universe: what the platform's environment has is used as it is (a version the
requirement refuses is an error: a plugin never replaces the platform's), and anything else must
be in the signed closure, at a version the requirement admits; the wheels are then fetched by
their exact version and held to the signed hashes (:func:`fetch_exact`).

The walk is no resolver: it takes the newest version that the first requirement naming a
distribution admits, and refuses a later requirement that version does not meet, naming both.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from importlib.metadata import Distribution, distribution, distributions
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import InvalidRequirement, Requirement
from packaging.tags import sys_tags
from packaging.utils import InvalidWheelFilename, canonicalize_name, parse_wheel_filename
from packaging.version import Version

from cloudapc.market.discovery import MARK
from cloudapc.market.wheels import WheelError, WheelFile, import_name


class ClosureError(ValueError):
    """A requirement that cannot be met as the store's rules ask: one line naming it."""


# -- the platform's environment --------------------------------------------------------------


def platform_path() -> list[str]:
    """This process's import path without the plugin store's folders (an in-process session
    puts one there)."""
    return [p for p in sys.path if not (p and os.path.isfile(os.path.join(p, MARK)))]


def platform_distributions() -> list[Distribution]:
    return list(distributions(path=platform_path()))


def platform_versions() -> dict[str, str]:
    """Every distribution of the platform's environment: canonical name to version."""
    out: dict[str, str] = {}
    for d in platform_distributions():
        name = d.metadata["Name"]
        if name:
            out.setdefault(canonicalize_name(name), d.version)
    return out


def distribution_names(d: Distribution) -> set[str]:
    """What ``d`` can be imported as: its RECORD's top-level entries and its top_level.txt (an
    editable install maps its packages from elsewhere, and names them only there)."""
    out = set((d.read_text("top_level.txt") or "").split())
    for line in (d.read_text("RECORD") or "").splitlines():
        path = line.split(",", 1)[0]
        top = path.split("/", 1)[0]
        name = import_name(top, "/" in path) if top and top != ".." else None
        if name is not None:
            out.add(name)
    return out


def platform_names() -> set[str]:
    """Every top-level name importable from the platform's environment: the entries of its
    import path's folders, and the names its distributions declare."""
    names: set[str] = set()
    for folder in platform_path():
        try:
            entries = list(os.scandir(folder or "."))
        except OSError:
            continue
        for e in entries:
            name = import_name(e.name, e.is_dir())
            if name is not None:
                names.add(name)
    for d in platform_distributions():
        names |= distribution_names(d)
    return names


def requirement(text: str, by: str) -> Requirement:
    try:
        req = Requirement(text)
    except InvalidRequirement as exc:
        raise ClosureError(f"{by}: requirement {text!r} cannot be read ({exc})") from None
    if req.url:
        raise ClosureError(f"{by}: requirement {text!r} names a URL, which no signature can "
                           f"cover: name a version on an index or in a wheelhouse")
    return req


def applies(req: Requirement, extras: Iterable[str] = ()) -> bool:
    """Whether ``req`` applies on this machine, for a distribution asked for with ``extras``."""
    if req.marker is None:
        return True
    env = {k: str(v) for k, v in default_environment().items()}
    return any(req.marker.evaluate({**env, "extra": e}) for e in ["", *extras])


def own_distributions() -> dict[str, Distribution]:
    """cloudapc and every distribution it requires, transitively, as installed here: the
    platform's own, which every site has and no vendor ships (by canonical name)."""
    have = {canonicalize_name(d.metadata["Name"]): d for d in platform_distributions()
            if d.metadata["Name"]}
    out: dict[str, Distribution] = {}
    todo: list[Distribution] = [distribution("cloudapc")]
    while todo:
        d = todo.pop()
        key = canonicalize_name(d.metadata["Name"])
        if key in out:
            continue
        out[key] = d
        for text in d.requires or ():
            req = Requirement(text)
            if applies(req) and canonicalize_name(req.name) in have:
                todo.append(have[canonicalize_name(req.name)])
    return out


def platform_own() -> tuple[dict[str, str], set[str]]:
    """The platform's own distributions (canonical name to version) and the top-level names
    they bring: what a vendor leaves out of its closure, and what no wheel of it may bring."""
    own = own_distributions()
    return ({k: d.version for k, d in own.items()},
            set().union(*(distribution_names(d) for d in own.values())))


# -- the walk --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Node:
    """One distribution of a closure: its version, its requirements, and what stands for it
    (a fetched wheel, or an entry of a signed manifest)."""

    name: str
    version: str
    requires: tuple[str, ...]
    item: object


def _merged(a: Requirement, b: Requirement) -> Requirement:
    """One requirement asking what both ask: every specifier, every extra."""
    extras = sorted(set(a.extras) | set(b.extras))
    return Requirement(f"{a.name}{f'[{chr(44).join(extras)}]' if extras else ''}"
                       f"{a.specifier & b.specifier}")


def _needs(node: Node, extras: set[str]) -> list[tuple[Requirement, str]]:
    """What ``node`` requires, asked for with ``extras``, with who asks."""
    parent = f"{node.name} {node.version}"
    return [(r, parent) for r in (requirement(t, parent) for t in node.requires)
            if applies(r, extras)]


def platform_requires(name: str) -> tuple[str, ...]:
    """The Requires-Dist of the platform's distribution ``name`` (none where it has none)."""
    for d in platform_distributions():
        if canonicalize_name(d.metadata["Name"] or "") == canonicalize_name(name):
            return tuple(d.requires or ())
    return ()


def walk(requires: Sequence[str], by: str, provided: Mapping[str, str],
         expand: Callable[[list[Requirement]], list[Node]],
         provided_requires: Callable[[str], Sequence[str]] = platform_requires) -> list[Node]:
    """The distributions ``requires`` needs that ``provided`` (canonical name to version) does
    not have, theirs after them, level by level: ``expand`` turns one level's requirements
    (each with every specifier asked of it in that level) into nodes, in order. Extras asked
    for a distribution already chosen, or one the platform has (its requirements read with
    ``provided_requires``), bring what they require at the next level."""
    chosen: dict[str, Node] = {}
    asked: dict[str, list[tuple[Requirement, str]]] = {}
    extras: dict[str, set[str]] = {}
    level = [(r, by) for r in (requirement(t, by) for t in requires) if applies(r)]
    out: list[Node] = []
    while level:
        new: dict[str, tuple[Requirement, str]] = {}
        later: list[tuple[Requirement, str]] = []
        for req, who in level:
            key = canonicalize_name(req.name)
            have = provided.get(key)
            if have is not None:
                if req.specifier and not req.specifier.contains(have, prereleases=True):
                    raise ClosureError(f"{who} needs {req}, and the platform has {req.name} "
                                       f"{have}, which a plugin may not replace")
                fresh = set(req.extras) - extras.setdefault(key, set())
                if fresh:  # the platform's copy, asked with extras: what they require
                    extras[key] |= fresh
                    later += _needs(Node(req.name, have, tuple(provided_requires(req.name)),
                                         None), fresh)
                continue
            node = chosen.get(key)
            if node is not None:
                if not req.specifier.contains(node.version, prereleases=True):
                    first = asked[key][0]
                    raise ClosureError(f"{who} needs {req}, and {first[1]} needs {first[0]}, "
                                       f"met by {node.name} {node.version}: no one version "
                                       f"meets both")
                fresh = set(req.extras) - extras[key]
                if fresh:
                    extras[key] |= fresh
                    later += _needs(node, fresh)
                continue
            asked.setdefault(key, []).append((req, who))
            earlier = new.get(key)
            new[key] = (req, who) if earlier is None else (_merged(earlier[0], req), earlier[1])
        level = later
        for (req, _), node in zip(new.values(), expand([r for r, _ in new.values()])
                                  if new else [], strict=True):
            key = canonicalize_name(req.name)
            for r, asker in asked[key]:
                if not r.specifier.contains(node.version, prereleases=True):
                    raise ClosureError(f"{asker} needs {r}, and the closure has {node.name} "
                                       f"{node.version}")
            chosen[key] = node
            out.append(node)
            extras[key] = {e for r, _ in asked[key] for e in r.extras}
            level += _needs(node, extras[key])
    return out


# -- fetching wheels --------------------------------------------------------------------------


def _pip_download(args: Sequence[str], into: Path, index: Sequence[str], what: str) -> None:
    cmd = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input", "-q",
           "download", "--no-deps", "--only-binary=:all:", "--dest", str(into), *index, *args]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["pip failed"])[-1]
        raise ClosureError(f"{what} could not be fetched as wheels: {last}")


def _find(folder: Path, name: str, version: str | None = None) -> Path | None:
    for path in sorted(folder.glob("*.whl")):
        try:
            dist, ver, _, _ = parse_wheel_filename(path.name)
        except InvalidWheelFilename:
            continue
        if dist == canonicalize_name(name) and (version is None or str(ver) == version):
            return path
    return None


def _local_folders(index: Sequence[str]) -> list[Path]:
    return [Path(index[i + 1]) for i, a in enumerate(index[:-1])
            if a == "--find-links" and Path(index[i + 1]).is_dir()]


def _best_local(folders: Sequence[Path], req: Requirement) -> Path | None:
    """The newest wheel of ``req`` in the local folders that this interpreter can install and
    the specifier admits (pre-releases only where it names one), as pip would choose it."""
    supported = set(sys_tags())
    best: tuple[Version, Path] | None = None
    for folder in folders:
        for path in folder.glob("*.whl"):
            try:
                dist, version, _, tags = parse_wheel_filename(path.name)
            except InvalidWheelFilename:
                continue
            if dist != canonicalize_name(req.name) or not tags & supported or \
                    not req.specifier.contains(version):
                continue
            if best is None or version > best[0]:
                best = (version, path)
    return best[1] if best else None


def fetch_by_spec(reqs: list[Requirement], into: Path, index: Sequence[str]) -> list[Path]:
    """The best wheel of each requirement (newest its specifier admits): from a local
    ``--find-links`` folder where one lies there, else fetched by pip from ``index`` (pip's
    options: ``--find-links``, ``--index-url``, ``--no-index``)."""
    local = _local_folders(index)
    found = {i: _best_local(local, r) for i, r in enumerate(reqs)}
    rest = [r for i, r in enumerate(reqs) if found[i] is None]
    if rest:
        into.mkdir(parents=True, exist_ok=True)
        _pip_download([str(r) for r in rest], into, index,
                      f"the requirements {', '.join(map(str, rest))}")
    out = []
    for i, r in enumerate(reqs):
        path = found[i] or _find(into, r.name)
        if path is None:
            raise ClosureError(f"pip fetched no wheel of {r}")
        out.append(path)
    return out


def fetch_exact(pins: Sequence[tuple[str, str, str]], into: Path, index: Sequence[str]
                ) -> list[Path]:
    """The wheels ``(name, version, file name)``: the very file from a local ``--find-links``
    folder where it lies there, else fetched by pip at that version."""
    local = _local_folders(index)
    out: dict[int, Path] = {}
    for i, (_, _, filename) in enumerate(pins):
        for folder in local:
            if (folder / filename).is_file():
                out[i] = folder / filename
                break
    rest = [i for i in range(len(pins)) if i not in out]
    if rest:
        into.mkdir(parents=True, exist_ok=True)
        _pip_download([f"{pins[i][0]}=={pins[i][1]}" for i in rest], into, index,
                      f"the signed requirements {', '.join(pins[i][0] for i in rest)}")
        for i in rest:
            found = _find(into, pins[i][0], pins[i][1])
            if found is None:
                raise ClosureError(f"pip fetched no wheel of {pins[i][0]} {pins[i][1]}")
            out[i] = found
    return [out[i] for i in range(len(pins))]


def resolve(plugin: WheelFile, provided: Mapping[str, str], into: Path, index: Sequence[str],
            read: Callable[[Path], WheelFile]) -> list[WheelFile]:
    """The requirement wheels ``plugin`` needs beyond ``provided``, fetched with pip's
    ``index`` options and each read with ``read`` (which holds it to the store's rules)."""
    def expand(reqs: list[Requirement]) -> list[Node]:
        nodes = []
        for path in fetch_by_spec(reqs, into, index):
            try:
                w = read(path)
            except WheelError as exc:
                raise ClosureError(str(exc)) from None
            nodes.append(Node(w.distribution, w.version, w.requires, w))
        return nodes

    nodes = walk(plugin.requires, plugin.label, provided, expand)
    return [n.item for n in nodes]  # type: ignore[misc]
