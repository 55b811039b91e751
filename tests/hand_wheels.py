"""Plugin and library wheels made by hand, file by file, so that each carries exactly the one
thing a test is about (a ``.pth``, a second controller, a package named ``sandbox``), and the
source of the sane controller they hold: one template, so that every such plugin is the same
controller except for what a test changes. Shared by the market and the sandbox tests."""

from __future__ import annotations

import base64
import hashlib
import zipfile
from collections.abc import Mapping
from pathlib import Path

HOLD = '''
import os, sys
from cloudapc.protocol import Controller, ControllerInfo, hookimpl


class Hold(Controller):
    """Holds the inputs where they are: sane, and inside every limit."""

    info = ControllerInfo(name={name!r}, version="0.0.1", vendor={vendor!r}, price={price},
                          bandwidth=10.0)

    def init(self, spec):
        pass

    def shadow_step(self, obs):
        return obs.u_prev

    def step(self, obs):
        return obs.u_prev

{extra}

@hookimpl
def cloudapc_controller():
    return Hold()
'''


def hold_source(name: str, vendor: str = "Store Ltd", price: float = 0.0, extra: str = ""
                ) -> str:
    """A plugin module whose controller holds the inputs where they are: entry point and
    ``ControllerInfo.name`` ``name``; ``extra``: more module code (an attack)."""
    return HOLD.format(name=name, vendor=vendor, price=price, extra=extra)


def wheel(folder: Path, dist: str, version: str, files: Mapping[str, str | bytes], *,
          entry_points: str = "", requires: tuple[str, ...] = ()) -> Path:
    """A wheel of distribution ``dist`` holding ``files`` (path in the wheel: content), with
    its metadata, ``entry_points`` (an entry_points.txt) and a RECORD that matches it."""
    info = f"{dist.replace('-', '_')}-{version}.dist-info"
    meta = (f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n"
            + "".join(f"Requires-Dist: {r}\n" for r in requires))
    members: dict[str, bytes] = {p: c.encode() if isinstance(c, str) else c
                                 for p, c in files.items()}
    members[f"{info}/METADATA"] = meta.encode()
    if entry_points:
        members[f"{info}/entry_points.txt"] = entry_points.encode()
    members[f"{info}/WHEEL"] = (b"Wheel-Version: 1.0\nGenerator: hand\nRoot-Is-Purelib: true\n"
                                b"Tag: py3-none-any\n")
    rows = []
    for path, data in members.items():
        digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=")
        rows.append(f"{path},sha256={digest.decode()},{len(data)}")
    members[f"{info}/RECORD"] = ("\n".join([*rows, f"{info}/RECORD,,"]) + "\n").encode()
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / f"{dist.replace('-', '_')}-{version}-py3-none-any.whl"
    with zipfile.ZipFile(out, "w") as zf:
        for path, data in members.items():
            zf.writestr(path, data)
    return out


def make_wheel(folder: Path, name: str = "held", *, dist: str | None = None,
               extra: dict[str, str] | None = None, scripts: dict[str, str] | None = None,
               requires: tuple[str, ...] = (), version: str = "1.0",
               source: str | None = None) -> Path:
    """A wheel of plugin ``name`` (package ``store_<name>``, its module ``source``, by default
    the sane controller's) with ``extra`` files besides its package (path in the wheel: text)
    and ``scripts`` (console script name: target)."""
    dist = dist or f"store-{name}"
    pkg = f"store_{name.replace('-', '_')}"
    eps = f"[cloudapc.controllers]\n{name} = {pkg}\n"
    if scripts:
        eps += "[console_scripts]\n" + "".join(f"{k} = {v}\n" for k, v in scripts.items())
    return wheel(folder, dist, version, {f"{pkg}/__init__.py": source or hold_source(name),
                                         **(extra or {})},
                 entry_points=eps, requires=requires)


def lib_wheel(folder: Path, name: str = "lib", version: str = "1.0",
              files: Mapping[str, str | bytes] | None = None,
              requires: tuple[str, ...] = (), entry_points: str = "") -> Path:
    """A library wheel a plugin may require: distribution ``store-<name>``, package
    ``store_<name>`` (or exactly ``files``)."""
    pkg = f"store_{name.replace('-', '_')}"
    return wheel(folder, f"store-{name}", version,
                 files if files is not None else {f"{pkg}/__init__.py": f"NAME = {name!r}\n"},
                 requires=requires, entry_points=entry_points)
