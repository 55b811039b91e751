"""Installing the suite's fixture plugin distributions: every distribution folder under one
source folder, into one ``pip install --target`` folder, with a single pip call (shared by the
sandbox and the conformance tests)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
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


def install_dists(src: Path, target: Path, work: Path) -> None:
    """Every folder of ``src`` with a pyproject.toml, installed into ``target``."""
    env = dict(os.environ)
    if not _can_build_wheels():
        # this interpreter's setuptools (< 70.1, no `wheel`) cannot build a wheel without build
        # isolation; bring a newer setuptools for the build backend only, in its own folder
        tools = work / "build-tools"
        _pip(["install", "--no-deps", "--target", str(tools), "setuptools>=70.1"])
        env["PYTHONPATH"] = str(tools)
    dists = sorted(str(d) for d in src.iterdir() if (d / "pyproject.toml").is_file())
    _pip(["install", "--no-deps", "--no-build-isolation", "--target", str(target), *dists],
         env=env)
