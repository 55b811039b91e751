"""What a wheel holds, and what the plugin store takes of it.

:func:`read_wheel` reads a wheel's archive (nothing is written, nothing runs) and refuses one
that is not a sound wheel: members outside the archive's root, links, duplicates, a RECORD that
does not match the files. :func:`plugin_wheel` and :func:`requirement_wheel` hold it to the
store's rules, the same for a vendor's plugin and for every requirement wheel that comes with it:
no ``.data`` (scripts, headers, data), no ``.pth``, no ``sitecustomize`` or ``usercustomize``, no
console or GUI script, no entry point in the platform's groups, and no top-level name that is a
standard-library module or a package the platform has (a requirement named ``sandbox``,
``cloudapc``, ``site``, ``encodings`` or ``json`` is refused). A plugin's wheel holds its one
package and its metadata, nothing else. :func:`disjoint` refuses two wheels of one store folder
that share a top-level name, and :func:`write_files` writes a checked wheel's files into a store
folder exactly as the archive holds them.
"""

from __future__ import annotations

import base64
import csv
import email
import hashlib
import io
import os
import stat
import sys
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property
from importlib.metadata import EntryPoint
from pathlib import Path

from packaging.utils import canonicalize_name

from cloudapc.market.names import name_problem
from cloudapc.protocol import ENTRY_POINT_GROUP

#: top-level names Python itself imports at start, whatever the path holds
STARTUP_NAMES = frozenset({"site", "sitecustomize", "usercustomize"})
#: files of an archive's RECORD that RECORD does not list with a hash
_UNHASHED = ("RECORD", "RECORD.jws", "RECORD.p7s")
#: endings of a top-level file that Python imports as a module
_MODULE_SUFFIXES = (".py", ".pyc", ".so", ".pyd")
#: what importlib.metadata takes for a distribution's metadata, in any case
_METADATA_SUFFIXES = (".dist-info", ".egg-info", ".egg", ".egg-link")
#: the most a wheel may unpack to: every member is read into memory before it is checked
MAX_UNPACKED = 512 << 20


def _metadata_folder(top: str) -> bool:
    return top.lower().endswith(_METADATA_SUFFIXES)


class WheelError(ValueError):
    """A wheel the store will not take: one line that names it and what it holds."""


@dataclass(frozen=True)
class WheelFile:
    """One wheel as read from its archive: its metadata, entry points, requirements, and every
    file it holds (by its path in the archive)."""

    path: Path
    sha256: str
    distribution: str
    version: str
    dist_info: str
    members: dict[str, bytes]
    entry_points: tuple[tuple[str, str, str], ...]  # (group, name, value)
    requires: tuple[str, ...]

    @property
    def key(self) -> str:
        return canonicalize_name(self.distribution)

    @property
    def label(self) -> str:
        return f"{self.distribution} {self.version}"

    @cached_property
    def tops(self) -> frozenset[str]:
        """Its top-level files and folders besides its ``.dist-info``."""
        return frozenset(n.split("/", 1)[0] for n in self.members) - {self.dist_info}

    @cached_property
    def importable(self) -> frozenset[str]:
        """The top-level names Python could import from it."""
        return frozenset(filter(None, (import_name(t, "/" in n) for n in self.members
                                       for t in [n.split("/", 1)[0]] if t != self.dist_info)))

    def hashes(self) -> dict[str, str]:
        """sha256 of every file it holds, by its path in the archive."""
        return {n: sha256(data) for n, data in self.members.items()}


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def import_name(top: str, is_folder: bool) -> str | None:
    """The module name a top-level entry is imported as, or None (``foo.libs/``, a README)."""
    if is_folder:
        return top if top.isidentifier() else None
    if top.endswith(_MODULE_SUFFIXES):
        name = top.split(".", 1)[0]
        return name if name.isidentifier() else None
    return None


def names_of(entries: Iterable[str]) -> set[str]:
    """The importable names among a folder's entries (names only: a name with a dot in it that
    is no module file, like ``foo.libs`` or ``foo-1.0.dist-info``, is none)."""
    out = set()
    for entry in entries:
        name = import_name(entry, "." not in entry)
        if name is not None:
            out.add(name)
    return out


# -- reading an archive ----------------------------------------------------------------------


def read_metadata(text: str) -> tuple[str, str, tuple[str, ...]]:
    """Name, version and Requires-Dist of a METADATA file, read with the parser
    ``importlib.metadata`` reads it with (the email package's), so that the name and version
    the store checks are the ones discovery finds; a Name or Version given twice, or with
    whitespace around it, is refused."""
    msg = email.message_from_string(text)
    out = []
    for key in ("Name", "Version"):
        values = msg.get_all(key) or []
        if len(values) != 1 or not values[0] or values[0] != values[0].strip():
            raise WheelError(f"its METADATA does not name one {key} plainly: {values!r:.80}")
        out.append(str(values[0]))
    return out[0], out[1], tuple(str(r) for r in msg.get_all("Requires-Dist") or ())


def parse_entry_points(text: str) -> tuple[tuple[str, str, str], ...]:
    """(group, name, value) of every entry point in an ``entry_points.txt``, read strictly:
    a line is blank, a ``#`` comment, a ``[group]`` or ``name = value`` from its first column.
    What Python's own reader (``importlib.metadata``, which the platform discovers plugins
    with) and other readers (configparser, which takes an indented line as the last value's
    continuation) could read differently is refused, so the entry points signed are the entry
    points found."""
    out = []
    group = None
    for n, line in enumerate(text.splitlines(), 1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        if line[0].isspace() or stripped.startswith(";"):  # a value's continuation, a comment
            raise WheelError(f"entry_points.txt line {n} is indented or starts with ';' "
                             f"(readers disagree on what it means)")
        if stripped.startswith("[") and stripped.endswith("]"):
            group = stripped.strip("[]")  # as importlib.metadata reads a section
            if not group or group != group.strip() or "[" in group or "]" in group:
                raise WheelError(f"entry_points.txt line {n} is not a plain [group]")
            continue
        name, sep, value = stripped.partition("=")
        if group is None or not sep or not name.strip() or not value.strip():
            raise WheelError(f"entry_points.txt line {n} is not `name = value` in a [group]")
        out.append((group, name.strip(), value.strip()))
    return tuple(out)


def _members(zf: zipfile.ZipFile, where: str) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    for info in zf.infolist():
        name = info.filename
        if name.endswith("/"):
            continue
        parts = name.split("/")
        if name.startswith("/") or "\\" in name or any(p in ("", ".", "..") for p in parts):
            raise WheelError(f"{where}: member {name!r} does not stay inside the wheel")
        if stat.S_ISLNK(info.external_attr >> 16):
            raise WheelError(f"{where}: member {name} is a symbolic link")
        if name in out:
            raise WheelError(f"{where}: member {name} is in it twice")
        out[name] = zf.read(info)
    return out


def _check_record(members: dict[str, bytes], info: str, where: str) -> None:
    """Every file listed in the RECORD with its hash, and nothing listed that is not there."""
    rows = {r[0]: r[1] for r in csv.reader(io.StringIO(
        members.get(f"{info}/RECORD", b"").decode(errors="replace"))) if len(r) >= 2}
    if not rows:
        raise WheelError(f"{where}: it has no RECORD")
    for name, data in members.items():
        if name in (f"{info}/{u}" for u in _UNHASHED):
            continue
        listed = rows.get(name)
        if listed is None:
            raise WheelError(f"{where}: {name} is not in its RECORD (an altered wheel)")
        algo, _, digest = listed.partition("=")
        if algo != "sha256" or digest != base64.urlsafe_b64encode(
                hashlib.sha256(data).digest()).rstrip(b"=").decode():
            raise WheelError(f"{where}: {name} does not match its RECORD (an altered wheel)")
    gone = sorted(set(rows) - set(members))
    if gone:
        raise WheelError(f"{where}: its RECORD lists {gone[0]}, which it does not hold")


def read_wheel(path: Path) -> WheelFile:
    """The wheel at ``path``, read and checked as an archive; :class:`WheelError` naming the
    first thing wrong with it."""
    if path.is_dir() or not path.name.endswith(".whl"):
        raise WheelError(f"{path}: only wheels are installed (an sdist or a source tree runs "
                         f"build code): build one with `pip wheel --no-deps -w dist {path}`")
    where = path.name
    try:
        raw = path.read_bytes()
        with zipfile.ZipFile(io.BytesIO(raw)) as zf:
            size = sum(i.file_size for i in zf.infolist())
            if size > MAX_UNPACKED:
                raise WheelError(f"{where}: it unpacks to {size >> 20} MiB, over the "
                                 f"{MAX_UNPACKED >> 20} MiB the store takes of a wheel")
            members = _members(zf, where)
    except WheelError:
        raise
    except Exception as exc:  # noqa: BLE001 - whatever the archive does, it is refused
        raise WheelError(f"{path}: not a readable wheel ({type(exc).__name__}: {exc})"
                         ) from None
    infos = {n.split("/")[0] for n in members if _metadata_folder(n.split("/")[0])}
    if len(infos) != 1 or not next(iter(infos)).endswith(".dist-info"):
        raise WheelError(f"{where}: a wheel holds exactly one .dist-info folder (and no other "
                         f"metadata folder: {', '.join(sorted(infos)) or 'none'})")
    info = infos.pop()
    try:
        dist, version, requires = read_metadata(members.get(f"{info}/METADATA", b"").decode())
        eps = parse_entry_points(members.get(f"{info}/entry_points.txt", b"").decode())
    except (WheelError, UnicodeDecodeError) as exc:
        raise WheelError(f"{where}: {exc}") from None
    expected = f"{dist.replace('-', '_')}-{version}.dist-info"
    stem, _, ver = info.removesuffix(".dist-info").rpartition("-")
    if canonicalize_name(stem) != canonicalize_name(dist) or ver != version:
        raise WheelError(f"{where}: its metadata folder {info} is not {expected}")
    _check_record(members, info, where)
    return WheelFile(path, sha256(raw), dist, version, info, members, eps, requires)


# -- the store's rules -----------------------------------------------------------------------


def taken_names(extra: Iterable[str] = ()) -> frozenset[str]:
    """Names no wheel may bring: the standard library's, the interpreter's built-in modules,
    those Python imports at start, and ``extra`` (the platform's packages)."""
    return frozenset(sys.stdlib_module_names) | frozenset(sys.builtin_module_names) | \
        STARTUP_NAMES | frozenset(extra)


def _why_taken(name: str, platform: frozenset[str]) -> str:
    if name in STARTUP_NAMES:
        return "a module Python imports at every start"
    if name in sys.stdlib_module_names or name in sys.builtin_module_names:
        return "a standard-library module"
    return "a package the platform has"


def _common(w: WheelFile, taken: frozenset[str], role: str) -> None:
    where = f"{w.path.name} ({role})"
    for top in sorted(w.tops):
        if top.endswith(".data"):
            raise WheelError(f"{where}: it carries {top}/ (scripts, headers or data installed "
                             f"outside its folder): refused")
        if top.endswith(".pth"):
            raise WheelError(f"{where}: it carries {top}, a .pth file (code run at every "
                             f"interpreter start): refused")
        if top == "__pycache__":
            raise WheelError(f"{where}: it carries a top-level __pycache__/ (bytecode that "
                             f"another top-level module would load): refused")
    for name in sorted(w.importable):
        if name in taken:
            raise WheelError(f"{where}: its top-level {name!r} is {_why_taken(name, taken)}, "
                             f"which it would shadow or stand in for: refused")
    for group, name, _ in w.entry_points:
        what = {"console_scripts": "a console script", "gui_scripts": "a GUI script"}.get(group)
        if what is not None:
            raise WheelError(f"{where}: it declares {what} {name!r} (a command on the site): "
                             f"refused")


def plugin_wheel(path: Path, taken: frozenset[str]) -> tuple[WheelFile, str]:
    """A vendor's plugin wheel and its one package, held to the store's rules."""
    w = read_wheel(path)
    where = w.path.name
    for group, name, _ in w.entry_points:
        if group != ENTRY_POINT_GROUP:
            what = {"console_scripts": "a console script", "gui_scripts": "a GUI script"}.get(
                group, f"an entry point in {group!r}")
            raise WheelError(f"{where}: it declares {what} {name!r}: a plugin brings a "
                             f"controller and nothing else")
    if not w.entry_points:
        raise WheelError(f"{where}: it declares no entry point in {ENTRY_POINT_GROUP!r}")
    for _, name, _ in w.entry_points:
        problem = name_problem(name)
        if problem is not None:
            raise WheelError(f"{where}: entry point {problem}")
    tops = set()
    for _, name, value in w.entry_points:
        found = EntryPoint(name, value, ENTRY_POINT_GROUP).pattern.match(value)
        module = found.group("module") if found else ""
        if not found or found.group("extras") or not all(
                p.isidentifier() for p in module.split(".")):
            raise WheelError(f"{where}: entry point {name!r} = {value!r} is not a module "
                             f"(or module:attribute) of its package, with no extras")
        tops.add(module.split(".")[0])
    if len(tops) != 1:
        raise WheelError(f"{where}: its entry points name more than one package: {sorted(tops)}")
    package = tops.pop()
    for n in w.members:
        top = n.split("/")[0]
        if top != w.dist_info and (top != package or "/" not in n):
            raise WheelError(f"{where}: it carries {n}, outside its package {package}/ and its "
                             f"metadata: refused (a .pth, a script, data or another package "
                             f"would reach beyond the plugin's own folder)")
    _common(w, taken, "the plugin")
    return w, package


def requirement_wheel(path: Path, taken: frozenset[str]) -> WheelFile:
    """A wheel a plugin requires, held to the store's rules."""
    w = read_wheel(path)
    for group, name, _ in w.entry_points:
        if group.split(".")[0] == "cloudapc":
            raise WheelError(f"{w.path.name} (a requirement): it declares an entry point "
                             f"{name!r} in the platform's group {group!r}: refused")
    _common(w, taken, "a requirement")
    return w


def disjoint(wheels: Sequence[WheelFile]) -> None:
    """Refuse wheels of one store folder that bring the same top-level file or folder."""
    owner: dict[str, WheelFile] = {}
    for w in wheels:
        for top in sorted(w.tops | {w.dist_info}):
            other = owner.setdefault(top, w)
            if other is not w:
                raise WheelError(f"{w.label} and {other.label} both bring {top}: one folder "
                                 f"holds a plugin and its requirements side by side, so no two "
                                 f"may share a top-level name")


def write_files(w: WheelFile, folder: Path) -> None:
    """Write every file of ``w`` into ``folder`` as the archive holds it (mode 0644); a file
    that is there already is an error: nothing is written over."""
    for name in sorted(w.members):
        target = folder / name
        target.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        with os.fdopen(fd, "wb") as f:
            f.write(w.members[name])
