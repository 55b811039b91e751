"""What the market tests share besides the wheels they make (``tests/hand_wheels.py``): the
platform's environment read file by file, which an install must leave as it was, and a store
folder read file by file."""

from __future__ import annotations

import hashlib
import os
import sysconfig
from pathlib import Path


def environment() -> dict[str, str]:
    """Every file of the platform's environment (its site-packages and scripts), with its
    size and modification time: what an install must leave as it was."""
    out = {}
    paths = sysconfig.get_paths()
    for root in {paths["purelib"], paths["platlib"], paths["scripts"]}:
        for dirpath, _, names in os.walk(root):
            for n in names:
                p = os.path.join(dirpath, n)
                try:
                    st = os.stat(p)
                except OSError:
                    continue
                out[p] = f"{st.st_size}:{st.st_mtime_ns}"
    return out


def tree_files(root: Path) -> dict[str, str]:
    """Every file under ``root`` with its sha256: a store folder compared file for file."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}
