"""Vendor keys, and the signed manifest of a plugin's whole closure (a DSSE envelope).

A vendor signs a manifest of what its plugin brings to a site, written into the plugin's wheel:
distribution, version, entry points, vendor, key id, protocol version, issue and expiry times,
the sha256 of every file of the plugin's wheel (its package and its metadata), and every
requirement wheel that is not the platform's own by name, version, wheel, the wheel's sha256 and
that of each file in it. The signature covers the payload type and the exact payload bytes
(DSSE's pre-authentication encoding), so a signature can never be passed off as another kind of
document, and nothing is re-serialised before checking. ``verify.py`` checks it; docs/trust.md.
"""

from __future__ import annotations

import base64
import csv
import hashlib
import io
import json
import os
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Literal

from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from pydantic import BaseModel, ConfigDict, Field

from cloudapc.market.wheels import WheelFile, sha256
from cloudapc.protocol import PROTOCOL_VERSION

PAYLOAD_TYPE = "application/vnd.cloudapc.manifest+json"
MANIFEST_NAME = "cloudapc-manifest.json"
SCHEMA: Literal["cloudapc.manifest/2"] = "cloudapc.manifest/2"
#: the form that signed the package's files only (entry points and requirements unchecked)
OLD_SCHEMAS = ("cloudapc.manifest/1",)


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


class SignedRequirement(BaseModel):
    """One requirement wheel of the closure: what a site fetches, and every file it holds."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    version: str
    wheel: str                # its file name
    sha256: str               # of the wheel file
    requires: tuple[str, ...]  # its Requires-Dist, as signed (the site walks them)
    files: dict[str, str]     # path in the wheel (and in the store folder) -> sha256 hex

    @property
    def dist_info(self) -> str:
        return _dist_info(self.files)


class Manifest(BaseModel):
    """What a vendor signs about one plugin distribution and its closure."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    schema_: Literal["cloudapc.manifest/2"] = Field(default=SCHEMA, alias="schema")
    distribution: str
    version: str
    entry_points: tuple[EntryPointRecord, ...]
    vendor: str
    key_id: str
    protocol_version: str = PROTOCOL_VERSION
    issued_at: datetime
    expires_at: datetime
    package: str
    #: every file of the plugin's wheel by its path in the wheel (the manifest itself left
    #: out, and the RECORD hashed without the manifest's line: see :func:`record_without`)
    files: dict[str, str]
    requirements: tuple[SignedRequirement, ...] = ()

    @property
    def dist_info(self) -> str:
        return _dist_info(self.files)

    @property
    def member(self) -> str:
        """Where the manifest lies in the wheel and in the store folder."""
        return f"{self.package}/{MANIFEST_NAME}"


def _dist_info(files: dict[str, str]) -> str:
    tops = {p.split("/", 1)[0] for p in files if p.split("/", 1)[0].endswith(".dist-info")}
    return tops.pop() if len(tops) == 1 else ""


def sign_manifest(manifest: Manifest, private: Ed25519PrivateKey) -> Envelope:
    payload = manifest.model_dump_json(by_alias=True).encode()
    sig = private.sign(pae(PAYLOAD_TYPE, payload))
    return Envelope(payloadType=PAYLOAD_TYPE, payload=base64.b64encode(payload).decode(),
                    signatures=(Signature(keyid=manifest.key_id,
                                          sig=base64.b64encode(sig).decode()),))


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


# -- signing a built wheel ---------------------------------------------------------------------


def record_without(record: bytes, member: str) -> bytes:
    """A RECORD without the line of ``member`` (the manifest, whose hash the RECORD holds and
    which cannot hold its own): what the manifest signs of the plugin's RECORD."""
    prefix = f"{member},".encode()
    return b"\n".join(line for line in record.split(b"\n") if not line.startswith(prefix))


def requirement_entry(w: WheelFile) -> SignedRequirement:
    return SignedRequirement(name=w.distribution, version=w.version, wheel=w.path.name,
                             sha256=w.sha256, requires=w.requires, files=w.hashes())


def build_manifest(w: WheelFile, package: str, private: Ed25519PrivateKey, vendor: str,
                   requirements: Sequence[WheelFile] = (), valid_days: float = 365.0,
                   now: datetime | None = None) -> Manifest:
    """The manifest of plugin wheel ``w`` (its package ``package``) and its closure."""
    member = f"{package}/{MANIFEST_NAME}"
    record = f"{w.dist_info}/RECORD"
    files = {n: h for n, h in w.hashes().items() if n not in (member, record)}
    files[record] = sha256(record_without(w.members.get(record, b""), member))
    now = now or datetime.now(UTC)
    return Manifest(distribution=w.distribution, version=w.version,
                    entry_points=tuple(EntryPointRecord(name=n, group=g, value=v)
                                       for g, n, v in w.entry_points),
                    vendor=vendor, key_id=key_id(private.public_key()), issued_at=now,
                    expires_at=now + timedelta(days=valid_days), package=package, files=files,
                    requirements=tuple(requirement_entry(r) for r in requirements))


def _record_with(record: bytes, member: str, body: bytes, info: str) -> bytes:
    """``record`` with ``member``'s line (its hash and size) just before the RECORD's own."""
    base = record_without(record, member)
    digest = base64.urlsafe_b64encode(hashlib.sha256(body).digest()).rstrip(b"=").decode()
    out = io.StringIO()
    csv.writer(out, lineterminator="").writerow([member, f"sha256={digest}", str(len(body))])
    lines = base.split(b"\n")
    at = next((i for i, line in enumerate(lines) if line.startswith(f"{info}/RECORD,".encode())),
              len(lines))
    return b"\n".join([*lines[:at], out.getvalue().encode(), *lines[at:]])


def write_into_wheel(w: WheelFile, manifest: Manifest, private: Ed25519PrivateKey,
                     out: Path) -> Path:
    """Write wheel ``w`` to ``out`` with the signed manifest in its package and its line in
    the RECORD; every other member as it was."""
    body = (json.dumps(sign_manifest(manifest, private).model_dump(), indent=2) + "\n").encode()
    member, record = manifest.member, f"{w.dist_info}/RECORD"
    contents = dict(w.members)
    contents[member] = body
    contents[record] = _record_with(w.members.get(record, b""), member, body, w.dist_info)
    order = [n for n in w.members if n not in (member, record)] + [member, record]
    tmp = out.with_name(out.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for n in order:
            zf.writestr(n, contents[n])
    tmp.replace(out)
    return out
