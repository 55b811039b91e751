"""``cloudapc-market new-vendor NAME --dir DIR``: a plugin distribution that passes the kit as
generated, for a vendor to start from (the files are in ``template/``)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from cloudapc.conformance.kit import KitError
from cloudapc.market.names import name_problem


def new_vendor(name: str, into: Path, vendor: str | None = None) -> list[Path]:
    """Write the distribution for plugin ``name`` into the folder ``into`` (new or empty)."""
    problem = name_problem(name)
    if problem is not None:
        raise KitError(f"plugin name: {problem}; e.g. acme-mpc")
    if into.exists() and (not into.is_dir() or any(into.iterdir())):
        raise KitError(f"{into} exists and is not an empty folder; give a new one")
    module = "cloudapc_vendor_" + name.replace("-", "_")
    words = {
        "name": name, "module": module, "distribution": f"cloudapc-vendor-{name}",
        "vendor": vendor or f"{name.replace('-', ' ').title()} Ltd",
        "cls": "".join(w.title() for w in name.split("-")) + "Controller",
    }
    if any(c in words["vendor"] for c in '"\\{}') or not words["vendor"].isprintable():
        raise KitError("the vendor name may not contain quotes, backslashes, braces or "
                       "control characters")
    files = {
        "pyproject.toml": "pyproject.toml.tmpl",
        f"src/{module}/__init__.py": "controller.py.tmpl",
        "tests/test_conformance.py": "test_conformance.py.tmpl",
        "README.md": "README.md.tmpl",
    }
    source = resources.files("cloudapc.conformance").joinpath("template")
    written = []
    for target, tmpl in files.items():
        path = into / target
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(source.joinpath(tmpl).read_text(encoding="utf-8").format(**words),
                        encoding="utf-8")
        written.append(path)
    return written
