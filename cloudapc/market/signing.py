"""Vendor keys, signed plugin manifests (DSSE envelopes) and their verification.

A vendor signs a manifest of its plugin: distribution, version, entry points, vendor, key id,
protocol version, issue and expiry times, and the sha256 of every file of the plugin's package.
The signature covers the payload type and the exact payload bytes (DSSE's pre-authentication
encoding), so a signature can never be passed off as another kind of document, and nothing is
re-serialised before checking. See docs/trust.md.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from cloudapc.protocol import PROTOCOL_VERSION

PAYLOAD_TYPE = "application/vnd.cloudapc.manifest+json"
MANIFEST_NAME = "cloudapc-manifest.json"
#: Files never hashed: bytecode caches, which Python writes after install, and the manifest.
_SKIPPED_DIRS = {"__pycache__"}
_SKIPPED_SUFFIXES = {".pyc", ".pyo"}


class SigningError(Exception):
    """A key or a manifest that cannot be used; the message says what to do."""


# -- keys -------------------------------------------------------------------------------------
class PublicKeyFile(BaseModel):
    """A vendor's public key as shipped and trusted: ``public_key`` is the raw key, base64."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    vendor: str = Field(min_length=1)
    key_id: str
    public_key: str
    demo: bool = False


def key_id(public: Ed25519PublicKey) -> str:
    """The first 16 hex digits of the sha256 of the raw public key."""
    raw = public.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return hashlib.sha256(raw).hexdigest()[:16]


def public_key_file(vendor: str, public: Ed25519PublicKey, demo: bool = False) -> PublicKeyFile:
    raw = public.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return PublicKeyFile(vendor=vendor, key_id=key_id(public),
                         public_key=base64.b64encode(raw).decode(), demo=demo)


def load_public(key: PublicKeyFile) -> Ed25519PublicKey:
    try:
        public = Ed25519PublicKey.from_public_bytes(base64.b64decode(key.public_key))
    except ValueError as exc:
        raise SigningError(f"key of {key.vendor!r} is not an Ed25519 public key: {exc}") from None
    if key_id(public) != key.key_id:
        raise SigningError(f"key of {key.vendor!r}: its key id does not match its key")
    return public


def new_key(vendor: str, out: Path, demo: bool = False) -> PublicKeyFile:
    """Write ``<out>/<key id>.key`` (private, mode 0600) and ``<out>/<key id>.pub.json``."""
    private = Ed25519PrivateKey.generate()
    pub = public_key_file(vendor, private.public_key(), demo=demo)
    out.mkdir(parents=True, exist_ok=True)
    secret = out / f"{pub.key_id}.key"
    fd = os.open(secret, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(private.private_bytes(serialization.Encoding.PEM,
                                      serialization.PrivateFormat.PKCS8,
                                      serialization.NoEncryption()))
    (out / f"{pub.key_id}.pub.json").write_text(pub.model_dump_json(indent=2) + "\n")
    return pub


def load_private(path: Path) -> Ed25519PrivateKey:
    try:
        key = serialization.load_pem_private_key(path.read_bytes(), password=None)
    except (OSError, ValueError, TypeError) as exc:
        raise SigningError(f"{path}: not a readable Ed25519 private key ({exc})") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise SigningError(f"{path}: not an Ed25519 private key")
    return key


# -- DSSE ----------------------------------------------------------------------------------------
def pae(payload_type: str, payload: bytes) -> bytes:
    """DSSE's pre-authentication encoding: what the signature actually covers."""
    t = payload_type.encode()
    return b"DSSEv1 %d %s %d %s" % (len(t), t, len(payload), payload)


class Signature(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    keyid: str
    sig: str


class Envelope(BaseModel):
    """A DSSE envelope: the exact payload bytes (base64), their type, the signatures."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    payloadType: str  # noqa: N815 - DSSE's field name
    payload: str
    signatures: tuple[Signature, ...]


class EntryPointRecord(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str
    group: str
    value: str


class Manifest(BaseModel):
    """What a vendor signs about one plugin distribution."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    schema_: str = Field(default="cloudapc.manifest/1", alias="schema")
    distribution: str
    version: str
    entry_points: tuple[EntryPointRecord, ...]
    vendor: str
    key_id: str
    protocol_version: str = PROTOCOL_VERSION
    issued_at: datetime
    expires_at: datetime
    package: str
    files: dict[str, str]  # path relative to the package's folder -> sha256 hex


def sign_manifest(manifest: Manifest, private: Ed25519PrivateKey) -> Envelope:
    payload = manifest.model_dump_json(by_alias=True).encode()
    sig = private.sign(pae(PAYLOAD_TYPE, payload))
    return Envelope(payloadType=PAYLOAD_TYPE, payload=base64.b64encode(payload).decode(),
                    signatures=(Signature(keyid=manifest.key_id,
                                          sig=base64.b64encode(sig).decode()),))


# -- files -------------------------------------------------------------------------------------
def package_files(package_dir: Path) -> dict[str, str]:
    """sha256 of every file under ``package_dir``, by relative path (no caches, no manifest)."""
    out = {}
    for path in sorted(package_dir.rglob("*")):
        rel = path.relative_to(package_dir)
        if (path.is_dir() or rel.as_posix() == MANIFEST_NAME or path.suffix in _SKIPPED_SUFFIXES
                or _SKIPPED_DIRS.intersection(rel.parts)):
            continue
        out[rel.as_posix()] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def build_manifest(
    *, distribution: str, version: str, entry_points: Iterable[EntryPointRecord], vendor: str,
    private: Ed25519PrivateKey, package_dir: Path, valid_days: float = 365.0,
    now: datetime | None = None,
) -> Manifest:
    now = now or datetime.now(UTC)
    return Manifest(distribution=distribution, version=version,
                    entry_points=tuple(entry_points), vendor=vendor,
                    key_id=key_id(private.public_key()), issued_at=now,
                    expires_at=now + timedelta(days=valid_days), package=package_dir.name,
                    files=package_files(package_dir))


# -- verification --------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Verdict:
    """``status`` is ``verified``, ``unsigned`` or ``refused``; ``reason`` says why."""

    status: str
    reason: str = ""
    key_id: str | None = None
    vendor: str | None = None

    @property
    def ok(self) -> bool:
        return self.status == "verified"


def verify(
    package_dir: Path, distribution: str, version: str, trusted: dict[str, PublicKeyFile],
    revoked: set[str], now: datetime | None = None,
) -> Verdict:
    """Check the manifest inside an installed (or source) package against its files on disk,
    the trusted keys and the revocation list. Reads files; imports nothing."""
    path = package_dir / MANIFEST_NAME
    if not path.is_file():
        return Verdict("unsigned", f"no {MANIFEST_NAME} in {package_dir.name}")
    try:
        env = Envelope.model_validate_json(path.read_bytes())
        payload = base64.b64decode(env.payload, validate=True)
    except (ValidationError, ValueError, OSError) as exc:
        return Verdict("refused", f"malformed manifest: {str(exc).splitlines()[0]}")
    if env.payloadType != PAYLOAD_TYPE:
        return Verdict("refused", f"the envelope holds a {env.payloadType!r}, not a manifest")
    if len(env.signatures) != 1:
        return Verdict("refused", "a manifest carries exactly one signature")
    sig = env.signatures[0]
    if sig.keyid in revoked:
        return Verdict("refused", f"key {sig.keyid} is revoked", sig.keyid)
    key = trusted.get(sig.keyid)
    if key is None:
        return Verdict("refused", f"unknown key {sig.keyid}: not in the trust store", sig.keyid)
    try:
        load_public(key).verify(base64.b64decode(sig.sig), pae(env.payloadType, payload))
    except (InvalidSignature, ValueError, SigningError):
        return Verdict("refused", "bad signature", sig.keyid)
    try:  # only now, signed bytes: parse them
        manifest = Manifest.model_validate_json(payload)
    except ValidationError as exc:
        return Verdict("refused", f"malformed manifest: {exc.errors()[0]['msg']}", sig.keyid)
    base = Verdict("refused", "", sig.keyid, manifest.vendor)
    if manifest.key_id != sig.keyid or manifest.vendor != key.vendor:
        return _why(base, "the manifest names another key or vendor than the signature")
    if manifest.distribution != distribution or manifest.version != version:
        return _why(base, f"the manifest is for {manifest.distribution} {manifest.version}, "
                          f"not {distribution} {version}")
    if (now or datetime.now(UTC)) > manifest.expires_at:
        return _why(base, f"the manifest expired on {manifest.expires_at:%Y-%m-%d}")
    on_disk = package_files(package_dir)
    for rel, digest in sorted(manifest.files.items()):
        if rel not in on_disk:
            return _why(base, f"file {rel} is missing")
        if on_disk[rel] != digest:
            return _why(base, f"file {rel} was changed")
    added = sorted(set(on_disk) - set(manifest.files))
    if added:
        return _why(base, f"file {added[0]} was added")
    return Verdict("verified", "", sig.keyid, manifest.vendor)


def _why(base: Verdict, reason: str) -> Verdict:
    return Verdict(base.status, reason, base.key_id, base.vendor)


def write_envelope(package_dir: Path, envelope: Envelope) -> Path:
    path = package_dir / MANIFEST_NAME
    path.write_text(json.dumps(envelope.model_dump(), indent=2) + "\n")
    return path


# -- signing a source tree ---------------------------------------------------------------------
def source_tree(path: Path) -> tuple[str, str, list[EntryPointRecord], Path]:
    """Distribution, version, entry points and the package folder of a plugin's source tree."""
    import tomllib

    try:
        project = tomllib.loads((path / "pyproject.toml").read_text())["project"]
        name, version = project["name"], project["version"]
    except (OSError, KeyError, tomllib.TOMLDecodeError) as exc:
        raise SigningError(f"{path}: not a plugin source tree with a pyproject.toml [project] "
                           f"name and version ({exc})") from None
    eps = [EntryPointRecord(name=n, group=g, value=v)
           for g, table in project.get("entry-points", {}).items() for n, v in table.items()]
    if not eps:
        raise SigningError(f"{path}: pyproject.toml declares no entry points")
    top = {e.value.split(":")[0].split(".")[0] for e in eps}
    if len(top) != 1:
        raise SigningError(f"{path}: the entry points name more than one package: {sorted(top)}")
    pkg = top.pop()
    for base in (path / "src", path):
        if (base / pkg / "__init__.py").is_file():
            return name, version, eps, base / pkg
    raise SigningError(f"{path}: no package folder {pkg}/ (looked in src/ and the root)")


def sign_tree(path: Path, private: Ed25519PrivateKey, vendor: str,
              valid_days: float = 365.0) -> Path:
    """Write a signed manifest into the package of the source tree at ``path``."""
    name, version, eps, package_dir = source_tree(path)
    manifest = build_manifest(distribution=name, version=version, entry_points=eps,
                              vendor=vendor, private=private, package_dir=package_dir,
                              valid_days=valid_days)
    return write_envelope(package_dir, sign_manifest(manifest, private))


# -- signing a built wheel ---------------------------------------------------------------------
def sign_wheel(path: Path, private: Ed25519PrivateKey, vendor: str,
               valid_days: float = 365.0) -> Path:
    """Write a signed manifest into the package inside a built wheel, and the wheel's RECORD
    entry for it, in place. The manifest hashes the package's files as the wheel holds them."""
    import configparser
    import csv
    import io
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
            contents = {n: zf.read(n) for n in names}
    except (OSError, zipfile.BadZipFile) as exc:
        raise SigningError(f"{path}: not a readable wheel ({exc})") from None
    dist_info = {n.split("/")[0] for n in names if n.split("/")[0].endswith(".dist-info")}
    if len(dist_info) != 1:
        raise SigningError(f"{path}: a wheel has exactly one .dist-info folder")
    info = dist_info.pop()
    meta = {k.lower(): v for k, v in (line.split(": ", 1) for line in
            contents[f"{info}/METADATA"].decode().splitlines() if ": " in line)}
    parser = configparser.ConfigParser(delimiters=("=",))
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read_string(contents.get(f"{info}/entry_points.txt", b"").decode())
    eps = [EntryPointRecord(name=n, group=g, value=v.strip())
           for g in parser.sections() for n, v in parser.items(g)]
    if not eps:
        raise SigningError(f"{path}: the wheel declares no entry points")
    top = {e.value.split(":")[0].split(".")[0] for e in eps}
    if len(top) != 1:
        raise SigningError(f"{path}: the entry points name more than one package")
    pkg = top.pop()
    files = {n[len(pkg) + 1:]: hashlib.sha256(data).hexdigest()
             for n, data in contents.items()
             if n.startswith(f"{pkg}/") and not n.endswith("/")
             and n != f"{pkg}/{MANIFEST_NAME}" and not n.endswith((".pyc", ".pyo"))
             and "__pycache__" not in n.split("/")}
    if not files:
        raise SigningError(f"{path}: no package {pkg}/ in the wheel")
    now = datetime.now(UTC)
    manifest = Manifest(distribution=meta["name"], version=meta["version"],
                        entry_points=tuple(eps), vendor=vendor,
                        key_id=key_id(private.public_key()), issued_at=now,
                        expires_at=now + timedelta(days=valid_days), package=pkg, files=files)
    body = (json.dumps(sign_manifest(manifest, private).model_dump(), indent=2) + "\n").encode()
    member = f"{pkg}/{MANIFEST_NAME}"
    contents[member] = body
    record_name = f"{info}/RECORD"
    rows = [r for r in csv.reader(io.StringIO(contents[record_name].decode())) if r and
            r[0] != member]
    digest = base64.urlsafe_b64encode(hashlib.sha256(body).digest()).rstrip(b"=").decode()
    rows.insert(len(rows) - 1, [member, f"sha256={digest}", str(len(body))])
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows(rows)
    contents[record_name] = out.getvalue().encode()
    order = [n for n in names if n != member and n != record_name] + [member, record_name]
    tmp = path.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for n in order:
            zf.writestr(n, contents[n])
    tmp.replace(path)
    return path
