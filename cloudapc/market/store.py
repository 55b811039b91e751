"""The site's plugin store: vendor code kept apart from the platform's environment.

``cloudapc-market install WHEEL|NAME`` checks a vendor's wheel *before* anything of it is
written: a wheel, never an sdist (no build code runs); nothing in it but its one package and its
metadata (no ``.pth`` file, no console or GUI script, no data files, no second top-level package
or module, no entry point outside ``cloudapc.controllers``); entry points named by the platform's
rules (``registry.py``); its signature verified by the trust store (an unsigned wheel only with
``--allow-unsigned``, development). Then pip installs it into the store, one folder per
distribution and version (``<store>/<distribution>-<version>/``), its requirements resolved
against the platform's environment: what the platform has is used as it is, never replaced
(pip runs with the platform's versions as constraints), and only what it lacks is installed
beside the plugin. Only that vendor's sandbox sees its folder (``sandbox/isolation.py``).

Where the store is: ``--store``, else ``$CLOUDAPC_STORE`` (folders separated by ``:``; installs
go to the first), else ``$XDG_DATA_HOME/cloudapc/plugins`` (``~/.local/share/cloudapc/plugins``).
"""

from __future__ import annotations

import configparser
import re
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from importlib.metadata import Distribution, distributions
from pathlib import Path

from packaging.requirements import InvalidRequirement, Requirement
from packaging.utils import canonicalize_name

from cloudapc.market.discovery import MARK, Stored, check_location, store_dirs, stored
from cloudapc.market.registry import name_problem
from cloudapc.market.signing import MANIFEST_NAME, Verdict, verify
from cloudapc.market.trust import TrustStore
from cloudapc.protocol import ENTRY_POINT_GROUP


class StoreError(ValueError):
    """A wheel the store will not take, or a store operation that failed: one line."""

# -- what a wheel may hold -------------------------------------------------------------------


@dataclass(frozen=True)
class Wheel:
    path: Path
    distribution: str
    version: str
    package: str
    dist_info: str
    entry_points: tuple[tuple[str, str], ...]  # (name, value) in cloudapc.controllers
    requires: tuple[str, ...]


def _metadata(text: str) -> tuple[str, str, list[str]]:
    fields: dict[str, list[str]] = {}
    for line in text.split("\n\n", 1)[0].splitlines():
        key, sep, value = line.partition(": ")
        if sep and not line.startswith((" ", "\t")):
            fields.setdefault(key.lower(), []).append(value.strip())
    try:
        return fields["name"][0], fields["version"][0], fields.get("requires-dist", [])
    except KeyError:
        raise StoreError("its METADATA names no Name or Version") from None


def inspect_wheel(path: Path) -> Wheel:
    """What the wheel at ``path`` installs; :class:`StoreError` naming the first thing in it
    that the store does not take. Reads the archive; writes and runs nothing."""
    if path.is_dir() or not path.name.endswith(".whl"):
        raise StoreError(f"{path}: only wheels are installed (an sdist or a source tree runs "
                         f"build code): build one with `pip wheel --no-deps -w dist {path}`")
    try:
        with zipfile.ZipFile(path) as zf:
            names = [n for n in zf.namelist() if not n.endswith("/")]
            read = {n: zf.read(n) for n in names if n.split("/")[0].endswith(".dist-info")}
    except (OSError, zipfile.BadZipFile) as exc:
        raise StoreError(f"{path}: not a readable wheel ({exc})") from None
    infos = {n.split("/")[0] for n in read}
    if len(infos) != 1:
        raise StoreError(f"{path}: a wheel holds exactly one .dist-info folder")
    info = infos.pop()
    dist, version, requires = _metadata(read.get(f"{info}/METADATA", b"").decode())
    parser = configparser.ConfigParser(delimiters=("=",), interpolation=None)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    try:
        parser.read_string(read.get(f"{info}/entry_points.txt", b"").decode())
    except configparser.Error as exc:
        raise StoreError(f"{path}: entry_points.txt cannot be read ({exc})") from None
    for group in parser.sections():
        if group != ENTRY_POINT_GROUP:
            what = {"console_scripts": "a console script", "gui_scripts": "a GUI script"}.get(
                group, f"an entry point in {group!r}")
            first = next(iter(parser[group]), "?")
            raise StoreError(f"{path}: it declares {what} {first!r}: a plugin brings a "
                             f"controller and nothing else")
    eps = tuple((n, v.strip()) for n, v in parser.items(ENTRY_POINT_GROUP)) \
        if parser.has_section(ENTRY_POINT_GROUP) else ()
    if not eps:
        raise StoreError(f"{path}: it declares no entry point in {ENTRY_POINT_GROUP!r}")
    for name, _ in eps:
        problem = name_problem(name)
        if problem is not None:
            raise StoreError(f"{path}: entry point {problem}")
    tops = {v.split(":")[0].split(".")[0].strip() for _, v in eps}
    if len(tops) != 1:
        raise StoreError(f"{path}: its entry points name more than one package: {sorted(tops)}")
    package = tops.pop()
    for n in names:
        top = n.split("/")[0]
        if top != info and (top != package or "/" not in n):
            raise StoreError(f"{path}: it carries {n}, outside its package {package}/ and its "
                             f"metadata: refused (a .pth, a script, data or another package "
                             f"would reach beyond the plugin's own folder)")
    return Wheel(path, dist, version, package, info, eps, tuple(requires))


def verify_wheel(wheel: Wheel, trust: TrustStore) -> Verdict:
    """The wheel's signed manifest against its package's files, before installing it."""
    with tempfile.TemporaryDirectory(prefix="cloudapc-verify-") as tmp, \
            zipfile.ZipFile(wheel.path) as zf:
        members = [n for n in zf.namelist() if n.startswith(f"{wheel.package}/")]
        for n in members:  # only names inside the package: inspect_wheel checked them
            target = Path(tmp) / n
            if ".." in Path(n).parts:
                raise StoreError(f"{wheel.path}: member {n} leaves its package")
            if not n.endswith("/"):
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(zf.read(n))
        package = Path(tmp) / wheel.package
        if not (package / MANIFEST_NAME).is_file():
            return Verdict("unsigned", f"no {MANIFEST_NAME} in {wheel.package}")
        return verify(package, wheel.distribution, wheel.version, trust.trusted, trust.revoked)


# -- requirements against the platform's environment -----------------------------------------


def missing_requirements(wheel: Wheel) -> list[str]:
    """The wheel's requirements the platform's environment does not meet (to install beside
    it); :class:`StoreError` where the platform has a version the requirement refuses."""
    have = {canonicalize_name(d.metadata["Name"]): d.version for d in distributions()}
    missing = []
    for text in wheel.requires:
        try:
            req = Requirement(text)
        except InvalidRequirement as exc:
            raise StoreError(f"{wheel.path}: requirement {text!r} cannot be read ({exc})"
                             ) from None
        if req.marker is not None and not req.marker.evaluate({"extra": ""}):
            continue
        version = have.get(canonicalize_name(req.name))
        if version is None:
            missing.append(str(req))
        elif req.specifier and not req.specifier.contains(version, prereleases=True):
            raise StoreError(f"{wheel.path}: it needs {req}, and the platform has "
                             f"{req.name} {version}, which a plugin may not replace")
    return missing


def _pip(args: Sequence[str], what: str) -> None:
    cmd = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input", "-q",
           *args]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["pip failed"])[-1]
        raise StoreError(f"{what}: {last}")


def _constraints(folder: Path) -> Path:
    """Every distribution of the platform's environment pinned at its installed version."""
    path = folder / "platform-constraints.txt"
    pins = sorted({f"{d.metadata['Name']}=={d.version}" for d in distributions()
                   if d.metadata["Name"] and re.fullmatch(r"[A-Za-z0-9._-]+",
                                                          d.metadata["Name"])
                   and not (d.read_text("direct_url.json") or "").count('"editable": true')})
    path.write_text("\n".join(pins) + "\n")
    return path


def _tops(d: Distribution) -> set[str]:
    """A distribution's top-level files and folders, from its RECORD (scripts left out)."""
    return {line.split(",", 1)[0].split("/", 1)[0]
            for line in (d.read_text("RECORD") or "").splitlines()} - {"", ".."}


def _drop_platform_copies(deps: Path) -> None:
    """Remove what pip put into ``deps`` that the platform's environment already has: the
    sandbox must see the platform's copy, and a copy first on the path would shadow it."""
    have = {canonicalize_name(d.metadata["Name"]) for d in distributions()}
    for d in list(distributions(path=[str(deps)])):
        if canonicalize_name(d.metadata["Name"]) in have:
            for top in _tops(d):
                target = deps / top
                if target.is_dir():
                    shutil.rmtree(target)
                elif target.is_file():
                    target.unlink()


def _copy_closure(deps: Path, requires: Sequence[str], folder: Path) -> None:
    """Copy into ``folder`` the distributions of ``deps`` that ``requires`` needs, and theirs:
    a plugin's folder holds its own requirements only, never another vendor's."""
    found: dict[str, Distribution] = {canonicalize_name(d.metadata["Name"]): d
                                      for d in distributions(path=[str(deps)])}
    todo = [Requirement(r).name for r in requires]
    seen: set[str] = set()
    while todo:
        key = canonicalize_name(todo.pop())
        if key in seen or key not in found:
            continue  # the platform's own, or met already
        seen.add(key)
        for text in found[key].requires or ():
            req = Requirement(text)
            if req.marker is None or req.marker.evaluate({"extra": ""}):
                todo.append(req.name)
    for dep in seen:
        for top in _tops(found[dep]):
            source = deps / top
            if source.is_dir():
                shutil.copytree(source, folder / top, dirs_exist_ok=True)
            elif source.is_file():
                shutil.copy2(source, folder / top)


# -- install, uninstall ----------------------------------------------------------------------



def _fetch(what: str, into: Path, index: Sequence[str]) -> Path:
    """``what``'s wheel: the file itself, or downloaded by name (wheels only)."""
    path = Path(what)
    if path.exists() or "/" in what or what.endswith(".whl"):
        if not path.exists():
            raise StoreError(f"{what} does not exist: give a wheel file or a distribution name")
        return path
    _pip(["download", "--no-deps", "--only-binary=:all:", "--dest", str(into), *index, what],
         f"{what} could not be downloaded as a wheel")
    wheels = sorted(into.glob("*.whl"))
    if len(wheels) != 1:
        raise StoreError(f"{what}: pip brought {len(wheels)} wheels, expected one")
    return wheels[0]


def _checked(path: Path, trust: TrustStore, allow_unsigned: bool) -> Wheel:
    wheel = inspect_wheel(path)
    verdict = verify_wheel(wheel, trust)
    if not (verdict.ok or (verdict.status == "unsigned" and allow_unsigned)):
        hint = " (--allow-unsigned installs it for development)" \
            if verdict.status == "unsigned" else ""
        raise StoreError(f"{wheel.path.name}: {verdict.status}: {verdict.reason}{hint}")
    return wheel


def install(what: str, trust: TrustStore, allow_unsigned: bool = False,
            root: Path | None = None, index: Sequence[str] = ()) -> Stored:
    """Check ``what`` (a wheel file, or a distribution name fetched from the index with pip's
    ``index`` options) and install it into the store; an installed version is replaced."""
    return install_all([what], trust, allow_unsigned, root, index)[0]


def install_all(whats: Sequence[str], trust: TrustStore, allow_unsigned: bool = False,
                root: Path | None = None, index: Sequence[str] = ()) -> list[Stored]:
    """:func:`install` for several wheels: every one is checked before anything is written
    (one refusal stops them all), then pip installs them in one call and their missing
    requirements in another, and each gets its own folder."""
    root = root or store_dirs()[0]
    check_location(root)
    with tempfile.TemporaryDirectory(prefix="cloudapc-install-") as tmp:
        work = Path(tmp)
        wheels = [_checked(_fetch(w, work / f"fetched-{i}", index), trust, allow_unsigned)
                  for i, w in enumerate(whats)]
        twice = [pkg for pkg, n in Counter(w.package for w in wheels).items() if n > 1]
        if twice:
            raise StoreError(f"two of the wheels bring the package {twice[0]}: install them "
                             f"one at a time")
        missing = [missing_requirements(w) for w in wheels]
        root.mkdir(parents=True, exist_ok=True)
        staging = root / f".staging-{uuid.uuid4().hex[:8]}"
        olds: list[Path] = []
        names = [f"{canonicalize_name(w.distribution)}-{w.version}" for w in wheels]
        try:
            _pip(["install", "--no-deps", "--no-compile", "--target", str(staging / "wheels"),
                  *(str(w.path) for w in wheels)], "the wheels could not be installed")
            needed = sorted({r for m in missing for r in m})
            if needed:
                _pip(["install", "--only-binary=:all:", "--no-compile", "--target",
                      str(staging / "deps"), "-c", str(_constraints(work)), *index, *needed],
                     f"the requirements {', '.join(needed)} could not be installed")
                _drop_platform_copies(staging / "deps")
            for w, name, reqs in zip(wheels, names, missing, strict=True):
                folder = staging / name
                folder.mkdir()
                for top in (w.package, w.dist_info):
                    (staging / "wheels" / top).rename(folder / top)
                _copy_closure(staging / "deps", reqs, folder)
                (folder / MARK).write_text(f"{w.distribution}\n{w.version}\n")
            for name in names:  # each version replaced whole, or not at all
                if (root / name).exists():
                    olds.append(root / f".old-{uuid.uuid4().hex[:8]}")
                    (root / name).rename(olds[-1])
                (staging / name).rename(root / name)
        finally:
            for path in (staging, *olds):
                shutil.rmtree(path, ignore_errors=True)
    by_folder = {s.folder.name: s for s in stored([root])}
    return [by_folder[name] for name in names]


def uninstall(name: str, version: str | None = None) -> list[Path]:
    """Remove the store's folders of the distribution (or the plugin entry point) ``name``, of
    every version or only ``version``; the folders removed."""
    gone = []
    for s in stored():
        eps = {ep.name for ep in s.dist.entry_points if ep.group == ENTRY_POINT_GROUP}
        if (canonicalize_name(s.distribution) == canonicalize_name(name) or name in eps) and (
                version is None or s.version == version):
            shutil.rmtree(s.folder)
            gone.append(s.folder)
    return gone
