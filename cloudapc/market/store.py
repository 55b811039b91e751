"""The site's plugin store: vendor code kept apart from the platform's environment, installed
exactly as its vendor signed it.

``cloudapc-market install WHEEL|NAME`` checks a vendor's wheel, and every requirement wheel that
comes with it, *before* anything of them is written:

- each wheel is held to the store's rules (``wheels.py``): wheels only (no build code runs), no
  ``.data``, ``.pth``, ``sitecustomize`` or ``usercustomize``, no console or GUI script, no entry
  point in the platform's groups, no top-level name that is a standard-library module or a
  package the platform has, and no two wheels of one folder sharing a top-level name; a
  plugin's wheel brings its one package and its metadata, its entry points named by the
  platform's rules;
- the plugin's signature is verified by the trust store (``verify.py``) against every file of
  its wheel (an unsigned wheel only with ``--allow-unsigned``, development);
- its requirements are walked (``closure.py``): what the platform's environment has is used as
  it is (a version the requirement refuses refuses the wheel: a plugin never replaces the
  platform's), and anything else must be in the signed closure, its wheel fetched at the signed
  version and refused, naming it, unless its hash is the signed one (unsigned: fetched by its
  specifier, and checked by the same rules).

Then the store writes the plugin's wheel and its requirement wheels, file for file as the
archives hold them, into one folder per distribution and version (``<store>/<dist>-<version>/``)
and verifies that folder against the manifest before moving it into place. Nothing of a wheel
runs at install: no pip install, no build, no bytecode. Only that vendor's sandbox sees its
folder (``sandbox/isolation.py``), and the folder is verified again at every load.

Where the store is: ``--store``, else ``$CLOUDAPC_STORE`` (folders separated by ``:``; installs
go to the first), else ``$XDG_DATA_HOME/cloudapc/plugins`` (``~/.local/share/cloudapc/plugins``).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import uuid
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib.metadata import PathDistribution, distributions
from pathlib import Path

from packaging.utils import canonicalize_name

from cloudapc.market.closure import (
    ClosureError,
    fetch_exact,
    platform_names,
    platform_versions,
    resolve,
)
from cloudapc.market.discovery import MARK, Stored, check_location, store_dirs, stored
from cloudapc.market.signing import Manifest, Verdict
from cloudapc.market.trust import TrustStore
from cloudapc.market.verify import check_folder, signed_closure, verify_wheel
from cloudapc.market.wheels import (
    WheelError,
    WheelFile,
    disjoint,
    plugin_wheel,
    requirement_wheel,
    sha256,
    taken_names,
    write_files,
)
from cloudapc.protocol import ENTRY_POINT_GROUP


class StoreError(ValueError):
    """A wheel the store will not take, or a store operation that failed: one line."""


@dataclass(frozen=True)
class Plan:
    """One plugin's store folder, every wheel of it checked, nothing written yet."""

    plugin: WheelFile
    package: str
    verdict: Verdict
    manifest: Manifest | None
    requirements: list[WheelFile] = field(default_factory=list)

    @property
    def folder(self) -> str:
        return f"{canonicalize_name(self.plugin.distribution)}-{self.plugin.version}"


@dataclass(frozen=True)
class Site:
    """What the platform's environment holds, read once per install: versions to meet
    requirements with, and the top-level names no wheel may bring."""

    provided: dict[str, str]
    taken: frozenset[str]

    @classmethod
    def here(cls) -> Site:
        return cls(platform_versions(), taken_names(platform_names()))


def _fetch(what: str, into: Path, index: Sequence[str]) -> Path:
    """``what``'s wheel: the file itself, or downloaded by name (wheels only)."""
    path = Path(what)
    if path.exists() or "/" in what or what.endswith(".whl"):
        if not path.exists():
            raise StoreError(f"{what} does not exist: give a wheel file or a distribution name")
        return path
    cmd = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input", "-q",
           "download", "--no-deps", "--only-binary=:all:", "--dest", str(into), *index, what]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["pip failed"])[-1]
        raise StoreError(f"{what} could not be downloaded as a wheel: {last}")
    wheels = sorted(into.glob("*.whl"))
    if len(wheels) != 1:
        raise StoreError(f"{what}: pip brought {len(wheels)} wheels, expected one")
    return wheels[0]


def signed_requirements(w: WheelFile, manifest: Manifest, site: Site, into: Path,
                        index: Sequence[str]) -> list[WheelFile]:
    """The requirement wheels plugin ``w`` needs beyond the platform, from its signed closure:
    each fetched at its signed version and refused unless it is the very wheel signed."""
    entries = signed_closure(w.requires, w.label, manifest, site.provided)
    paths = fetch_exact([(s.name, s.version, s.wheel) for s in entries], into, index)
    wheels = []
    for s, path in zip(entries, paths, strict=True):
        got = sha256(path.read_bytes())
        if got != s.sha256:
            raise StoreError(f"requirement {s.name} {s.version}: its wheel {path.name} is not "
                             f"the one the vendor signed (sha256 {got[:16]}, signed "
                             f"{s.sha256[:16]}): refused")
        rw = requirement_wheel(path, site.taken)
        if (canonicalize_name(rw.distribution), rw.version) != (canonicalize_name(s.name),
                                                               s.version):
            raise StoreError(f"requirement {s.name} {s.version}: its wheel holds {rw.label}")
        wheels.append(rw)
    return wheels


def checked(path: Path, trust: TrustStore, allow_unsigned: bool, site: Site) -> Plan:
    """A plugin's wheel held to the store's rules and its signature verified, its requirements
    not yet walked; writes nothing."""
    w, package = plugin_wheel(path, site.taken)
    verdict, manifest = verify_wheel(w, package, trust.trusted, trust.revoked)
    if not (verdict.ok or (verdict.status == "unsigned" and allow_unsigned)):
        hint = " (--allow-unsigned installs it for development)" \
            if verdict.status == "unsigned" else ""
        raise StoreError(f"{w.path.name}: {verdict.status}: {verdict.reason}{hint}")
    return Plan(w, package, verdict, manifest)


def with_requirements(p: Plan, site: Site, work: Path, index: Sequence[str]) -> Plan:
    """``p`` with the requirement wheels it needs, fetched and checked; writes nothing."""
    if p.manifest is not None:
        reqs = signed_requirements(p.plugin, p.manifest, site, work, index)
    else:
        reqs = resolve(p.plugin, site.provided, work, index,
                       lambda path: requirement_wheel(path, site.taken))
    disjoint([p.plugin, *reqs])
    return Plan(p.plugin, p.package, p.verdict, p.manifest, reqs)


def _write(p: Plan, folder: Path, site: Site) -> None:
    folder.mkdir(parents=True)
    for w in (p.plugin, *p.requirements):
        write_files(w, folder)
    (folder / MARK).write_text(f"{p.plugin.distribution}\n{p.plugin.version}\n")
    wheels = (p.plugin, *p.requirements)
    for w in wheels:  # each metadata folder read by importlib as the name and version checked
        d = PathDistribution(folder / w.dist_info)
        if (canonicalize_name(d.metadata["Name"] or "?"), d.version) != (w.key, w.version):
            raise StoreError(f"{w.label}: importlib reads its metadata as {d.metadata['Name']}"
                             f" {d.version}, not as the store checked it")
    if len(list(distributions(path=[str(folder)]))) != len(wheels):
        raise StoreError(f"{p.plugin.label} as written holds a distribution not checked")
    if p.manifest is not None:  # what was written is what was signed, or nothing lands
        problem = check_folder(folder, p.manifest, site.provided)
        if problem is not None:
            raise StoreError(f"{p.plugin.label} as written does not verify: {problem}")


def install(what: str, trust: TrustStore, allow_unsigned: bool = False,
            root: Path | None = None, index: Sequence[str] = ()) -> Stored:
    """Check ``what`` (a wheel file, or a distribution name fetched from the index with pip's
    ``index`` options) and install it into the store; an installed version is replaced."""
    return install_all([what], trust, allow_unsigned, root, index)[0]


def install_all(whats: Sequence[str], trust: TrustStore, allow_unsigned: bool = False,
                root: Path | None = None, index: Sequence[str] = ()) -> list[Stored]:
    """:func:`install` for several wheels: every one, with its requirements, is checked
    before anything is written (one refusal stops them all); each gets its own folder."""
    root = root or store_dirs()[0]
    check_location(root)
    site = Site.here()
    with tempfile.TemporaryDirectory(prefix="cloudapc-install-") as tmp:
        work = Path(tmp)
        try:  # every plugin's own wheel first (offline), then what each requires
            plans = [checked(_fetch(w, work / f"fetched-{i}", index), trust, allow_unsigned,
                             site) for i, w in enumerate(whats)]
            plans = [with_requirements(p, site, work / f"requirements-{i}",
                                       [*index, "--find-links", str(p.plugin.path.parent)])
                     for i, p in enumerate(plans)]  # a wheel's own folder: what `sign` put there
        except (WheelError, ClosureError) as exc:
            raise StoreError(str(exc)) from None
        twice = [pkg for pkg, n in Counter(p.package for p in plans).items() if n > 1]
        if twice:
            raise StoreError(f"two of the wheels bring the package {twice[0]}: install them "
                             f"one at a time")
        root.mkdir(parents=True, exist_ok=True)
        staging = root / f".staging-{uuid.uuid4().hex[:8]}"
        olds: list[Path] = []
        try:
            for p in plans:
                _write(p, staging / p.folder, site)
            for p in plans:  # each version replaced whole, or not at all
                if (root / p.folder).exists():
                    olds.append(root / f".old-{uuid.uuid4().hex[:8]}")
                    (root / p.folder).rename(olds[-1])
                (staging / p.folder).rename(root / p.folder)
        finally:
            for path in (staging, *olds):
                shutil.rmtree(path, ignore_errors=True)
    by_folder = {s.folder.name: s for s in stored([root])}
    return [by_folder[p.folder] for p in plans]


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
