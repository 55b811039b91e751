"""The trust store (trusted vendor keys and revocations) and the verification of installed plugins.

The store is a folder: ``keys/<key id>.pub.json`` for each trusted key and ``revoked.json``, a
list of key ids. Its place: ``--trust-dir``, else ``$CLOUDAPC_TRUST_DIR``, else
``$XDG_CONFIG_HOME/cloudapc/trust`` (``~/.config/cloudapc/trust``). The embedded demo site also
trusts the reference vendors' demo keys shipped in ``cloudapc/market/demo_keys`` (labelled demo:
never for production).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from pydantic import ValidationError

from cloudapc.market.discovery import PluginEntry, installed_plugins
from cloudapc.market.signing import PublicKeyFile, SigningError, Verdict, load_public
from cloudapc.market.verify import verify_environment, verify_folder
from sandbox.isolation import module_paths

ENV = "CLOUDAPC_TRUST_DIR"


def default_dir() -> Path:
    if os.environ.get(ENV):
        return Path(os.environ[ENV])
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "cloudapc" / "trust"


def _read_key(path: Path) -> PublicKeyFile:
    try:
        key = PublicKeyFile.model_validate_json(path.read_bytes())
    except (OSError, ValidationError) as exc:
        raise SigningError(f"{path}: not a cloudapc public key file ({str(exc).splitlines()[0]})"
                           ) from None
    load_public(key)  # the id must match the key
    return key


def demo_keys() -> dict[str, PublicKeyFile]:
    out = {}
    for item in resources.files("cloudapc.market").joinpath("demo_keys").iterdir():
        if item.name.endswith(".pub.json"):
            key = PublicKeyFile.model_validate_json(item.read_bytes())
            out[key.key_id] = key
    return out


@dataclass
class TrustStore:
    path: Path
    keys: dict[str, PublicKeyFile]
    revoked: set[str]
    demo: dict[str, PublicKeyFile]

    @classmethod
    def load(cls, path: Path | None = None, include_demo: bool = True) -> TrustStore:
        path = path or default_dir()
        keys = {}
        if (path / "keys").is_dir():
            for f in sorted((path / "keys").glob("*.pub.json")):
                key = _read_key(f)
                keys[key.key_id] = key
        revoked: set[str] = set()
        if (path / "revoked.json").is_file():
            try:
                revoked = set(json.loads((path / "revoked.json").read_text()))
            except (ValueError, TypeError) as exc:
                raise SigningError(f"{path / 'revoked.json'}: not a list of key ids ({exc})"
                                   ) from None
        return cls(path, keys, revoked, demo_keys() if include_demo else {})

    @property
    def trusted(self) -> dict[str, PublicKeyFile]:
        return {**self.demo, **self.keys}

    def add(self, key_file: Path) -> PublicKeyFile:
        key = _read_key(key_file)
        (self.path / "keys").mkdir(parents=True, exist_ok=True)
        (self.path / "keys" / f"{key.key_id}.pub.json").write_text(
            key.model_dump_json(indent=2) + "\n")
        self.keys[key.key_id] = key
        return key

    def revoke(self, key_id: str) -> None:
        self.revoked.add(key_id)
        self.path.mkdir(parents=True, exist_ok=True)
        (self.path / "revoked.json").write_text(json.dumps(sorted(self.revoked), indent=2))


@dataclass(frozen=True, slots=True)
class PluginStatus:
    """An installed plugin and the verdict on its signature."""

    plugin: PluginEntry
    verdict: Verdict


def check_plugin(plugin: PluginEntry, store: TrustStore) -> PluginStatus:
    """Verify one installed plugin's manifest against what is installed: its whole store
    folder, or, installed in an environment, its package: nothing is imported."""
    package = plugin.value.split(":")[0].split(".")[0].strip()
    if plugin.home is not None:
        return PluginStatus(plugin, verify_folder(Path(plugin.home), package,
                                                  plugin.distribution, plugin.version,
                                                  store.trusted, store.revoked))
    paths = [Path(p) for p in module_paths(plugin.entry_point, plugin.home)]
    dirs = [p for p in paths if p.is_dir()]
    if len(dirs) != 1:
        return PluginStatus(plugin, Verdict("refused", "its module is not one package folder "
                                                       "(a manifest lives in the package)"))
    dist = plugin.entry_point.dist
    text = (dist.read_text("entry_points.txt") or "") if dist is not None else ""
    return PluginStatus(plugin, verify_environment(dirs[0], text, plugin.distribution,
                                                   plugin.version, store.trusted,
                                                   store.revoked))


def check_installed(store: TrustStore) -> list[PluginStatus]:
    return [check_plugin(p, store) for p in installed_plugins()]


@dataclass(frozen=True)
class Admission:
    """Which plugins may run: verified ones, and unsigned ones when ``allow_unsigned``
    (development). A refused plugin never runs."""

    store: TrustStore
    allow_unsigned: bool = False

    def check(self, plugin: PluginEntry) -> Verdict:
        return check_plugin(plugin, self.store).verdict

    def admits(self, verdict: Verdict) -> bool:
        return verdict.ok or (verdict.status == "unsigned" and self.allow_unsigned)

    def require(self, plugin: PluginEntry) -> Verdict:
        """The verdict, or :class:`SigningError` when the plugin may not run."""
        verdict = self.check(plugin)
        if not self.admits(verdict):
            hint = (" (--allow-unsigned runs unsigned plugins for development)"
                    if verdict.status == "unsigned" else "")
            raise SigningError(f"plugin {plugin.name!r} is {verdict.status}: {verdict.reason}"
                               f"{hint}")
        return verdict
