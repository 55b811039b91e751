"""Installing the suite's fixture plugin distributions as a site installs a vendor's: every
distribution folder under one source folder built into wheels (a single ``pip wheel`` call), each
wheel installed into a plugin store of the tests' own with the store's ``install`` (shared by the
sandbox and the conformance tests). Runs see the fixtures' store before the site's own, which
holds the reference vendors (``store_path``)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import zipfile
from collections.abc import Sequence
from pathlib import Path

import pytest


def _can_build_wheels() -> bool:
    """setuptools builds wheels by itself from 70.1 on; before, it needs the `wheel` package."""
    if importlib.util.find_spec("wheel") is not None:
        return True
    try:
        from importlib.metadata import version
        major, minor = (int(p) for p in version("setuptools").split(".")[:2])
    except Exception:
        return False
    return (major, minor) >= (70, 1)


def _pip(args: Sequence[str], env: dict[str, str] | None = None) -> None:
    cmd = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q", *args]
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    if done.returncode != 0:
        pytest.fail(f"{' '.join(cmd)} failed:\n{done.stdout[-2000:]}\n{done.stderr[-4000:]}")


def store_path(*stores: Path) -> str:
    """``$CLOUDAPC_STORE`` for a run that sees ``stores`` and then the site's own store."""
    from cloudapc.market.discovery import store_dirs

    return os.pathsep.join([*map(str, stores), *map(str, store_dirs())])


def build_wheels(dists: Sequence[Path | str], into: Path, work: Path) -> list[Path]:
    """The wheels of the distribution folders ``dists``, built with one pip call."""
    env = dict(os.environ)
    if not _can_build_wheels():
        # this interpreter's setuptools (< 70.1, no `wheel`) cannot build a wheel without build
        # isolation; bring a newer setuptools for the build backend only, in its own folder
        tools = work / "build-tools"
        _pip(["install", "--no-deps", "--target", str(tools), "setuptools>=70.1"])
        env["PYTHONPATH"] = str(tools)
    _pip(["wheel", "--no-deps", "--no-build-isolation", "-w", str(into), *map(str, dists)],
         env=env)
    return sorted(into.glob("*.whl"))


def install_dists(src: Path, target: Path, work: Path) -> None:
    """Every folder of ``src`` with a pyproject.toml built into a wheel; each plugin's (a wheel
    with entry points) installed into the store at ``target``, the other wheels being libraries
    the plugins require, which the store installs beside each from the wheels' folder as from an
    index (unsigned taken: the tests' plugins are unsigned)."""
    from cloudapc.market.store import install_all
    from cloudapc.market.trust import TrustStore

    dists = sorted(d for d in src.iterdir() if (d / "pyproject.toml").is_file())
    plugins = []
    for wheel in build_wheels(dists, work / "wheels", work):
        with zipfile.ZipFile(wheel) as zf:
            if any(n.endswith(".dist-info/entry_points.txt") for n in zf.namelist()):
                plugins.append(str(wheel))  # the others are libraries the plugins require
    install_all(plugins, TrustStore.load(work / "no-trust"), allow_unsigned=True, root=target,
                index=["--no-index", "--find-links", str(work / "wheels")])
