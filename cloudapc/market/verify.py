"""Verification of a plugin's signed manifest: of its wheel before it is installed, and of its
store folder at every load.

:func:`open_envelope` checks the envelope (its type, its one signature, a trusted and unrevoked
key, the manifest's form, its distribution, version, vendor and expiry); then what the manifest
names is held against what is there. In a wheel (:func:`verify_wheel`): every file but the
manifest, by its hash, and its entry points. In a store folder (:func:`verify_folder`): the
whole folder, walked: the plugin's files, its entry points, and every requirement of the signed
closure that the platform does not have, file by file; a file, folder, entry point or
requirement changed, added or missing is a refusal that names it. A plugin installed in an
environment rather than the store (a vendor's own, where the kit finds it) is checked for its
package and entry points only (:func:`verify_environment`): the rest of the environment is not
the plugin's. Reads files; imports nothing.
"""

from __future__ import annotations

import base64
import binascii
import json
import os
import stat
from collections.abc import Iterable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from pydantic import ValidationError

from cloudapc.market.closure import ClosureError, Node, platform_versions, walk
from cloudapc.market.discovery import MARK
from cloudapc.market.signing import (
    MANIFEST_NAME,
    OLD_SCHEMAS,
    PAYLOAD_TYPE,
    Envelope,
    Manifest,
    PublicKeyFile,
    SignedRequirement,
    SigningError,
    Verdict,
    load_public,
    pae,
    record_without,
)
from cloudapc.market.wheels import (
    WheelError,
    WheelFile,
    parse_entry_points,
    read_metadata,
    sha256,
)

RESIGN = ("re-sign its built wheel with `cloudapc-market sign WHEEL --key KEY --vendor NAME`, "
          "which signs the whole closure")


def open_envelope(raw: bytes, distribution: str, version: str,
                  trusted: Mapping[str, PublicKeyFile], revoked: set[str],
                  now: datetime | None = None) -> tuple[Manifest | None, Verdict]:
    """The signed manifest in ``raw`` and the verdict on its envelope: ``refused`` with the
    reason (no manifest then), or ``verified`` with the manifest, whose contents are still to
    be held against the files."""
    try:
        env = Envelope.model_validate_json(raw)
        payload = base64.b64decode(env.payload, validate=True)
    except (ValidationError, ValueError, binascii.Error) as exc:
        return None, Verdict("refused", f"malformed manifest: {str(exc).splitlines()[0]}")
    if env.payloadType != PAYLOAD_TYPE:
        return None, Verdict("refused", f"the envelope holds a {env.payloadType!r}, not a "
                                        f"manifest")
    if len(env.signatures) != 1:
        return None, Verdict("refused", "a manifest carries exactly one signature")
    sig = env.signatures[0]
    if sig.keyid in revoked:
        return None, Verdict("refused", f"key {sig.keyid} is revoked", sig.keyid)
    key = trusted.get(sig.keyid)
    if key is None:
        return None, Verdict("refused", f"unknown key {sig.keyid}: not in the trust store",
                             sig.keyid)
    try:
        load_public(key).verify(base64.b64decode(sig.sig), pae(env.payloadType, payload))
    except (InvalidSignature, ValueError, SigningError):
        return None, Verdict("refused", "bad signature", sig.keyid)
    base = Verdict("refused", "", sig.keyid, key.vendor)
    try:  # only now, signed bytes: parse them
        schema = json.loads(payload).get("schema")
    except (ValueError, AttributeError):
        schema = None
    if schema in OLD_SCHEMAS:
        return None, _why(base, f"a manifest of the old form ({schema}, which signed the "
                                f"package's files only): {RESIGN}")
    try:
        manifest = Manifest.model_validate_json(payload)
    except ValidationError as exc:
        return None, _why(base, f"malformed manifest: {exc.errors()[0]['msg']}")
    if manifest.key_id != sig.keyid or manifest.vendor != key.vendor:
        return None, _why(base, "the manifest names another key or vendor than the signature")
    if manifest.distribution != distribution or manifest.version != version:
        return None, _why(base, f"the manifest is for {manifest.distribution} "
                                f"{manifest.version}, not {distribution} {version}")
    if (now or datetime.now(UTC)) > manifest.expires_at:
        return None, _why(base, f"the manifest expired on {manifest.expires_at:%Y-%m-%d}")
    return manifest, Verdict("verified", "", sig.keyid, manifest.vendor)


def _why(base: Verdict, reason: str) -> Verdict:
    return Verdict(base.status, reason, base.key_id, base.vendor)


def _refused(verdict: Verdict, reason: str) -> Verdict:
    return Verdict("refused", reason, verdict.key_id, verdict.vendor)


# -- what the manifest names, held against what is there ------------------------------------


def _entry_points(manifest: Manifest, text: str) -> str | None:
    """Why the entry points in ``text`` are not the signed ones, or None."""
    try:
        found = set(parse_entry_points(text))
    except WheelError as exc:
        return str(exc)
    signed = {(e.group, e.name, e.value) for e in manifest.entry_points}
    for group, name, value in sorted(found - signed):
        return (f"entry point {name!r} ({group} = {value}) is not in the signed manifest (an "
                f"entry point added after signing)")
    for group, name, value in sorted(signed - found):
        return f"entry point {name!r} ({group} = {value}) of the signed manifest is missing"
    return None


def _compare(expected: Mapping[str, str], found: Mapping[str, str],
             owners: Mapping[str, str]) -> str | None:
    """Why the files ``found`` (path: sha256) are not ``expected``: the first changed or
    missing file, else the first added one, named with whose it is; None when they match."""
    for path in sorted(expected):
        whose = owners.get(path, "")
        if path not in found:
            return f"{whose}file {path} is missing"
        if found[path] != expected[path]:
            return f"{whose}file {path} was changed"
    for path in sorted(set(found) - set(expected)):
        bytecode = " (bytecode: nothing may write into the store)" if path.endswith(
            (".pyc", ".pyo")) else ""
        return f"file {path} was added{bytecode}"
    return None


def verify_wheel(w: WheelFile, package: str, trusted: Mapping[str, PublicKeyFile],
                 revoked: set[str]) -> tuple[Verdict, Manifest | None]:
    """The signed manifest in plugin wheel ``w`` against the wheel's own files."""
    member = f"{package}/{MANIFEST_NAME}"
    raw = w.members.get(member)
    if raw is None:
        return Verdict("unsigned", f"no {MANIFEST_NAME} in {package}"), None
    manifest, verdict = open_envelope(raw, w.distribution, w.version, trusted, revoked)
    if manifest is None:
        return verdict, None
    if manifest.package != package:
        return _refused(verdict, f"the manifest is for the package {manifest.package}"), None
    problem = _entry_points(manifest, w.members.get(f"{w.dist_info}/entry_points.txt",
                                                    b"").decode(errors="replace"))
    found = {n: h for n, h in w.hashes().items() if n != member}
    record = f"{w.dist_info}/RECORD"
    if record in found:
        found[record] = sha256(record_without(w.members[record], member))
    problem = problem or _compare(manifest.files, found, {})
    return (_refused(verdict, problem), None) if problem else (verdict, manifest)


def _walk(folder: Path) -> tuple[dict[str, str], set[str], str | None]:
    """Every file under ``folder`` (relative path: sha256) and every folder, or why the tree
    cannot be read as files (a link, a device, a pipe)."""
    files: dict[str, str] = {}
    dirs: set[str] = set()
    for root, subdirs, names in os.walk(folder):
        rel = os.path.relpath(root, folder)
        for name in [*subdirs, *names]:
            path = os.path.join(root, name)
            shown = os.path.normpath(os.path.join(rel, name))
            mode = os.lstat(path).st_mode
            if stat.S_ISLNK(mode):
                return files, dirs, f"{shown} is a symbolic link"
            if stat.S_ISDIR(mode):
                dirs.add(shown)
            elif stat.S_ISREG(mode):
                with open(path, "rb") as f:
                    files[shown] = sha256(f.read())
            else:
                return files, dirs, f"{shown} is not a file"
    return files, dirs, None


def _parents(paths: Iterable[str]) -> set[str]:
    out: set[str] = set()
    for p in paths:
        parts = p.split("/")[:-1]
        out.update("/".join(parts[:i]) for i in range(1, len(parts) + 1))
    return out


def signed_closure(requires: Sequence[str], label: str, manifest: Manifest,
                   provided: Mapping[str, str]) -> list[SignedRequirement]:
    """The entries of the signed closure this site needs: ``requires`` walked with the
    signed entries for its universe, what the platform has (``provided``) left out, each
    requirement's markers evaluated here. :class:`ClosureError` for a requirement the
    platform does not meet that is not in the signed closure, naming it."""
    signed = {canonicalize_name(r.name): r for r in manifest.requirements}

    def expand(reqs: list[Requirement]) -> list[Node]:
        out = []
        for req in reqs:
            s = signed.get(canonicalize_name(req.name))
            if s is None:
                raise ClosureError(f"requirement {req} is neither the platform's nor in the "
                                   f"signed closure: refused (the vendor signs every "
                                   f"requirement the platform lacks with `cloudapc-market "
                                   f"sign`, on a machine whose markers match the site's)")
            out.append(Node(s.name, s.version, s.requires, s))
        return out

    return [n.item for n in walk(requires, label, provided, expand)]  # type: ignore[misc]


def check_folder(folder: Path, manifest: Manifest, provided: Mapping[str, str] | None = None
                 ) -> str | None:
    """Why the store folder ``folder`` is not what ``manifest`` signed, or None: its entry
    points, every file, every folder, and each signed requirement present in full; and every
    requirement this site needs (``signed_closure``; ``provided``, read off the platform's
    environment by default, is what the platform has) present."""
    member = manifest.member
    info = manifest.dist_info
    try:
        text = (folder / info / "entry_points.txt").read_text(errors="replace")
    except OSError:
        text = ""
    problem = _entry_points(manifest, text)
    if problem:
        return problem
    found, dirs, problem = _walk(folder)
    if problem:
        return problem
    found.pop(MARK, None)
    if found.pop(member, None) is None:
        return f"file {member} is missing"
    record = f"{info}/RECORD"
    if record in found:
        found[record] = sha256(record_without((folder / record).read_bytes(), member))
    expected = dict(manifest.files)
    owners: dict[str, str] = {}
    present = [r for r in manifest.requirements if (folder / r.dist_info).is_dir()]
    for r in present:
        expected.update(r.files)
        owners.update(dict.fromkeys(r.files, f"requirement {r.name} {r.version}: "))
    problem = _compare(expected, found, owners)
    if problem:
        return problem
    for d in sorted(dirs - _parents([*expected, member])):
        return f"folder {d}/ was added"
    if len(present) == len(manifest.requirements):
        return None
    # only now, the files as signed: which requirements this site needs
    _, _, requires = read_metadata((folder / info / "METADATA").read_text(errors="replace"))
    try:
        needed = signed_closure(requires, manifest.distribution, manifest,
                                provided if provided is not None else platform_versions())
    except ClosureError as exc:
        return str(exc)
    for r in needed:
        if r not in present:
            return (f"requirement {r.name} {r.version} of the signed closure is missing, and "
                    f"the platform does not have it: install the plugin again")
    return None


def verify_folder(folder: Path, package: str, distribution: str, version: str,
                  trusted: Mapping[str, PublicKeyFile], revoked: set[str],
                  provided: Mapping[str, str] | None = None,
                  now: datetime | None = None) -> Verdict:
    """The plugin in store folder ``folder`` (its package ``package``) against its manifest."""
    path = folder / package / MANIFEST_NAME
    try:
        raw = path.read_bytes()
    except OSError:
        return Verdict("unsigned", f"no {MANIFEST_NAME} in {package}")
    manifest, verdict = open_envelope(raw, distribution, version, trusted, revoked, now)
    if manifest is None:
        return verdict
    if manifest.package != package:
        return _refused(verdict, f"the manifest is for the package {manifest.package}")
    problem = check_folder(folder, manifest, provided)
    return _refused(verdict, problem) if problem else verdict


def verify_environment(package_dir: Path, entry_points_text: str, distribution: str,
                       version: str, trusted: Mapping[str, PublicKeyFile], revoked: set[str],
                       now: datetime | None = None) -> Verdict:
    """A plugin installed in an environment: its manifest against its package's files (the
    environment's bytecode left out) and its entry points."""
    path = package_dir / MANIFEST_NAME
    try:
        raw = path.read_bytes()
    except OSError:
        return Verdict("unsigned", f"no {MANIFEST_NAME} in {package_dir.name}")
    manifest, verdict = open_envelope(raw, distribution, version, trusted, revoked, now)
    if manifest is None:
        return verdict
    problem = _entry_points(manifest, entry_points_text)
    if problem is None:
        found, _, problem = _walk(package_dir)
        prefix = f"{manifest.package}/"
        found = {prefix + p: h for p, h in found.items() if "__pycache__" not in p.split("/")
                 and p != MANIFEST_NAME}
        expected = {p: h for p, h in manifest.files.items() if p.startswith(prefix)}
        problem = problem or _compare(expected, found, {})
    return _refused(verdict, problem) if problem else verdict
