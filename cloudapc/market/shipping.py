"""The vendor's side of the store: a plugin built into a wheel and signed with its closure, in
one step (``cloudapc-market sign``).

The wheel is built from a source tree with ``pip wheel --no-deps`` (or taken as built), held to
the store's rules, and its requirements resolved (``closure.py``): every one that is not the
platform's own, from a wheelhouse or an index, each wheel held to the same rules. The manifest
signs the plugin's files and entry points and every requirement wheel by name, version, wheel
and hashes; it goes into the plugin's wheel, and the requirement wheels are put beside it, so
that the folder is what the vendor hands a site (``cloudapc-market install --find-links DIR``).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from cloudapc.market.closure import ClosureError, platform_own, resolve
from cloudapc.market.signing import Manifest, SigningError, build_manifest, write_into_wheel
from cloudapc.market.wheels import (
    WheelError,
    disjoint,
    plugin_wheel,
    requirement_wheel,
    taken_names,
)


@dataclass(frozen=True)
class Shipped:
    """A signed plugin wheel and the requirement wheels beside it."""

    wheel: Path
    requirements: tuple[Path, ...]
    manifest: Manifest


def build_wheel(tree: Path, out: Path) -> Path:
    """The wheel ``pip wheel --no-deps`` builds of the plugin's source tree, in ``out``."""
    if not (tree / "pyproject.toml").is_file():
        raise SigningError(f"{tree}: not a plugin's source tree (no pyproject.toml) and not a "
                           f"wheel")
    with tempfile.TemporaryDirectory(prefix="cloudapc-build-") as tmp:
        done = subprocess.run([sys.executable, "-m", "pip", "--disable-pip-version-check",
                               "wheel", "-q", "--no-deps", "-w", tmp, str(tree)],
                              capture_output=True, text=True, timeout=1800)
        built = sorted(Path(tmp).glob("*.whl"))
        if done.returncode != 0 or len(built) != 1:
            last = (done.stderr.strip().splitlines() or ["pip built no single wheel"])[-1]
            raise SigningError(f"{tree} could not be built into a wheel: {last}")
        out.mkdir(parents=True, exist_ok=True)
        return Path(shutil.copy2(built[0], out / built[0].name))


def sign(path: Path, private: Ed25519PrivateKey, vendor: str, valid_days: float = 365.0,
         index: Sequence[str] = (), out: Path | None = None) -> Shipped:
    """Sign the plugin at ``path`` (a built wheel, or a source tree built first) with its
    whole closure, resolved with pip's ``index`` options. The signed wheel and the
    requirement wheels go to ``out`` (default: beside the wheel; a tree's ``dist/``)."""
    if path.is_dir():
        out = out or path / "dist"
        path = build_wheel(path, out)
    elif not path.is_file():
        raise SigningError(f"{path} does not exist: give a plugin's wheel or source tree")
    out = out or path.parent
    own, names = platform_own()
    taken = taken_names(names)
    try:
        w, package = plugin_wheel(path, taken)
        with tempfile.TemporaryDirectory(prefix="cloudapc-sign-") as tmp:
            reqs = resolve(w, own, Path(tmp), index, lambda p: requirement_wheel(p, taken))
            disjoint([w, *reqs])
            out.mkdir(parents=True, exist_ok=True)
            beside = []
            for r in reqs:
                target = out / r.path.name  # the very wheel signed, over any stale one
                if not target.exists() or target.read_bytes() != r.path.read_bytes():
                    shutil.copy2(r.path, target)
                beside.append(target)
    except (WheelError, ClosureError) as exc:
        raise SigningError(str(exc)) from None
    manifest = build_manifest(w, package, private, vendor, reqs, valid_days)
    signed = write_into_wheel(w, manifest, private, out / path.name)
    return Shipped(signed, tuple(beside), manifest)
