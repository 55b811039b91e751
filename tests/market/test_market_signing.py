"""Keys, signed manifests and their verification (docs/trust.md): every refusal reason, on a
plugin's wheel before it is installed and on its store folder, walked at every load; the old
form of manifest refused with how to re-sign; a plugin installed by pip into an environment
(where the kit finds a vendor's); the reference vendors' demo signatures."""

from __future__ import annotations

import base64
import json
import os
import stat
import subprocess
import sys
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from hand_wheels import make_wheel

from cloudapc.market import find_plugin
from cloudapc.market.shipping import sign
from cloudapc.market.signing import (
    MANIFEST_NAME,
    PAYLOAD_TYPE,
    Envelope,
    Signature,
    key_id,
    load_private,
    new_key,
    pae,
)
from cloudapc.market.store import StoreError, install
from cloudapc.market.trust import Admission, TrustStore, check_plugin
from cloudapc.market.verify import verify_environment, verify_folder, verify_wheel
from cloudapc.market.wheels import plugin_wheel, taken_names

VENDOR = "Test Vendor Ltd"
PACKAGE = "store_held"
DIST, VERSION = "store-held", "1.0"


@dataclass
class Signed:
    wheel: Path
    folder: Path      # the plugin's folder in the store
    trust: TrustStore
    key: Path
    key_id: str

    @property
    def manifest(self) -> Path:
        return self.folder / PACKAGE / MANIFEST_NAME


@pytest.fixture()
def signed(tmp_path: Path) -> Signed:
    """A plugin's wheel signed with a fresh key and installed into a store of the test's own,
    and a trust store trusting that key (no demo keys)."""
    keys = tmp_path / "keys"
    pub = new_key(VENDOR, keys)
    trust = TrustStore.load(tmp_path / "trust", include_demo=False)
    trust.add(keys / f"{pub.key_id}.pub.json")
    wheel = make_wheel(tmp_path / "dist")
    sign(wheel, load_private(keys / f"{pub.key_id}.key"), VENDOR)
    s = install(str(wheel), trust, root=tmp_path / "store")
    return Signed(wheel, s.folder, trust, keys / f"{pub.key_id}.key", pub.key_id)


def _verify(s: Signed, trust: TrustStore | None = None, dist: str = DIST,
            version: str = VERSION):  # type: ignore[no-untyped-def]
    t = trust or s.trust
    return verify_folder(s.folder, PACKAGE, dist, version, t.trusted, t.revoked)


def _envelope(s: Signed) -> dict:  # type: ignore[type-arg]
    return json.loads(s.manifest.read_text())


def _write(s: Signed, env: dict) -> None:  # type: ignore[type-arg]
    s.manifest.write_text(json.dumps(env))


def test_private_key_is_0600_and_never_printed(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "cloudapc.cli", "keys", "new", "--vendor", VENDOR,
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    (secret,) = tmp_path.glob("*.key")
    assert stat.S_IMODE(secret.stat().st_mode) == 0o600
    assert "PRIVATE" not in out.stdout and secret.read_text() not in out.stdout
    pub = json.loads(next(tmp_path.glob("*.pub.json")).read_text())
    assert secret.stem == pub["key_id"] and pub["vendor"] == VENDOR and pub["demo"] is False


def test_a_signed_wheel_verifies_before_and_after_install(signed: Signed) -> None:
    w, package = plugin_wheel(signed.wheel, taken_names())
    before, manifest = verify_wheel(w, package, signed.trust.trusted, signed.trust.revoked)
    assert before.ok and manifest is not None
    assert set(manifest.files) == set(w.members) - {f"{PACKAGE}/{MANIFEST_NAME}"}
    v = _verify(signed)
    assert (v.status, v.key_id, v.vendor) == ("verified", signed.key_id, VENDOR)


def test_no_manifest_is_unsigned(signed: Signed) -> None:
    signed.manifest.unlink()
    v = _verify(signed)
    assert v.status == "unsigned" and "no cloudapc-manifest.json" in v.reason


def test_bad_signature(signed: Signed) -> None:
    env = _envelope(signed)
    sig = bytearray(base64.b64decode(env["signatures"][0]["sig"]))
    sig[0] ^= 1
    env["signatures"][0]["sig"] = base64.b64encode(bytes(sig)).decode()
    _write(signed, env)
    assert _verify(signed).reason == "bad signature"


def test_payload_changed_after_signing_is_a_bad_signature(signed: Signed) -> None:
    env = _envelope(signed)
    payload = json.loads(base64.b64decode(env["payload"]))
    payload["version"] = "9.9.9"
    env["payload"] = base64.b64encode(json.dumps(payload).encode()).decode()
    _write(signed, env)
    assert _verify(signed, version="9.9.9").reason == "bad signature"


def test_signature_cannot_pass_as_another_document_type(signed: Signed) -> None:
    """DSSE: the signature covers the type too. Relabelled, the envelope is refused, and the
    same bytes under another type do not verify against the signature."""
    env = _envelope(signed)
    env["payloadType"] = "application/vnd.other+json"
    _write(signed, env)
    assert "not a manifest" in _verify(signed).reason
    payload = base64.b64decode(env["payload"])
    assert pae(PAYLOAD_TYPE, payload) != pae("application/vnd.other+json", payload)


def test_unknown_key(signed: Signed, tmp_path: Path) -> None:
    empty = TrustStore.load(tmp_path / "other", include_demo=False)
    v = _verify(signed, empty)
    assert v.status == "refused" and v.reason.startswith(f"unknown key {signed.key_id}")


def test_revoked_key(signed: Signed) -> None:
    signed.trust.revoke(signed.key_id)
    reloaded = TrustStore.load(signed.trust.path, include_demo=False)  # persisted
    assert _verify(signed, reloaded).reason == f"key {signed.key_id} is revoked"


def test_an_expired_manifest_is_refused_at_install(signed: Signed, tmp_path: Path) -> None:
    wheel = make_wheel(tmp_path / "expired")
    sign(wheel, load_private(signed.key), VENDOR, valid_days=-1)
    with pytest.raises(StoreError, match="refused: the manifest expired on"):
        install(str(wheel), signed.trust, root=tmp_path / "other-store")


def test_manifest_for_another_distribution_or_version(signed: Signed) -> None:
    assert "not store-other 1.0" in _verify(signed, dist="store-other").reason
    assert "not store-held 2.0" in _verify(signed, version="2.0").reason


def test_malformed_manifest_and_a_strict_envelope(signed: Signed) -> None:
    env = _envelope(signed)
    env["extra"] = 1
    with pytest.raises(ValueError):
        Envelope.model_validate(env)
    signed.manifest.write_text("{not json")
    assert _verify(signed).reason.startswith("malformed manifest")


def test_a_file_changed_missing_or_added_in_the_store_is_named(signed: Signed) -> None:
    """Bytecode too: nothing may write into the store, and a ``__pycache__`` entry whose header
    matches its source would be loaded in its place."""
    init = signed.folder / PACKAGE / "__init__.py"
    original = init.read_text()
    init.write_text(original + "\n# tampered\n")
    assert _verify(signed).reason == f"file {PACKAGE}/__init__.py was changed"
    init.unlink()
    assert _verify(signed).reason == f"file {PACKAGE}/__init__.py is missing"
    init.write_text(original)
    assert _verify(signed).ok
    for added, said in ((f"{PACKAGE}/extra.py", "was added"),
                        (f"{PACKAGE}/__pycache__/x.cpython-311.pyc", "was added (bytecode"),
                        ("sitecustomize.py", "was added")):
        path = signed.folder / added
        path.parent.mkdir(exist_ok=True)
        path.write_text("import os\n")
        assert _verify(signed).reason.startswith(f"file {added} {said}"), added
        path.unlink()
    (signed.folder / PACKAGE / "__pycache__").rmdir()
    (signed.folder / "sandbox").mkdir()
    assert _verify(signed).reason == "folder sandbox/ was added"
    (signed.folder / "sandbox").rmdir()
    (signed.folder / "evil.py").symlink_to(init)
    assert _verify(signed).reason == "evil.py is a symbolic link"
    (signed.folder / "evil.py").unlink()
    assert _verify(signed).ok


def test_an_entry_point_edited_in_the_store_is_named(signed: Signed) -> None:
    eps = signed.folder / f"store_held-{VERSION}.dist-info" / "entry_points.txt"
    original = eps.read_text()
    eps.write_text(original + "lmpc = store_held\n")
    assert _verify(signed).reason.startswith("entry point 'lmpc' (cloudapc.controllers = "
                                             "store_held) is not in the signed manifest")
    eps.write_text(original.replace("held = ", "holds = "))
    assert "entry point 'holds'" in _verify(signed).reason
    eps.write_text(original + "\n")  # the same entry points, another file
    assert _verify(signed).reason == f"file store_held-{VERSION}.dist-info/entry_points.txt " \
                                     f"was changed"


def test_a_manifest_of_the_old_form_is_refused_with_how_to_re_sign(signed: Signed) -> None:
    """The old form signed the package's files only: its entry points and requirements went
    unchecked. Validly signed by a trusted key, it is still refused."""
    now = datetime.now(UTC)
    old = {"schema": "cloudapc.manifest/1", "distribution": DIST, "version": VERSION,
           "entry_points": [{"name": "held", "group": "cloudapc.controllers",
                             "value": PACKAGE}],
           "vendor": VENDOR, "key_id": signed.key_id, "protocol_version": "1.0",
           "issued_at": now.isoformat(), "expires_at": (now + timedelta(days=9)).isoformat(),
           "package": PACKAGE, "files": {}}
    payload = json.dumps(old).encode()
    private = load_private(signed.key)
    env = Envelope(payloadType=PAYLOAD_TYPE, payload=base64.b64encode(payload).decode(),
                   signatures=(Signature(keyid=key_id(private.public_key()), sig=base64.b64encode(
                       private.sign(pae(PAYLOAD_TYPE, payload))).decode()),))
    signed.manifest.write_text(env.model_dump_json())
    v = _verify(signed)
    assert v.status == "refused" and v.vendor == VENDOR
    assert "old form (cloudapc.manifest/1" in v.reason
    assert "cloudapc-market sign WHEEL --key KEY --vendor NAME" in v.reason


def test_installed_in_an_environment_its_package_and_entry_points_are_checked(
        signed: Signed, tmp_path: Path) -> None:
    """pip installs a vendor's signed wheel into its own environment (where the kit finds
    it): the package's files and the entry points are held to the manifest, pip's bytecode
    and the rest of the environment are not the plugin's."""
    target = tmp_path / "site"
    done = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet",
                           "--target", str(target), str(signed.wheel)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    package = target / PACKAGE
    eps = target / f"store_held-{VERSION}.dist-info" / "entry_points.txt"

    def check() -> str:
        t = signed.trust
        v = verify_environment(package, eps.read_text(), DIST, VERSION, t.trusted, t.revoked)
        return "ok" if v.ok else v.reason

    assert check() == "ok"
    (package / "__pycache__").mkdir(exist_ok=True)
    (package / "__pycache__" / "x.cpython-311.pyc").write_bytes(b"pip compiles")
    assert check() == "ok"
    (package / "backdoor.py").write_text("")
    assert check() == f"file {PACKAGE}/backdoor.py was added"
    (package / "backdoor.py").unlink()
    eps.write_text(eps.read_text() + "nmpc = store_held\n")
    assert check().startswith("entry point 'nmpc'")


@pytest.mark.parametrize("name", ["inverse", "lmpc", "nmpc"])
def test_the_installed_reference_vendors_are_signed_with_their_demo_keys(name: str) -> None:
    """Signed as they are built (vendor_plugins/build.py), their whole closure: the manifest
    names their entry point and every file of their wheel, and no requirement beyond the
    platform's own."""
    store = TrustStore.load(Path("/nonexistent-trust-store"))  # demo keys only
    plugin = find_plugin(name)
    verdict = check_plugin(plugin, store).verdict
    assert verdict.ok, (f"the installed {name} does not verify ({verdict.reason}): build and "
                        f"install it again: python vendor_plugins/build.py DIR && "
                        f"cloudapc-market install DIR/*.whl")
    assert store.demo[verdict.key_id or ""].demo
    assert plugin.home is not None
    raw = json.loads((Path(plugin.home) / plugin.value / MANIFEST_NAME).read_text())
    manifest = json.loads(base64.b64decode(raw["payload"]))
    assert manifest["schema"] == "cloudapc.manifest/2" and manifest["requirements"] == []
    assert [e["name"] for e in manifest["entry_points"]] == [name]


def test_demo_keys_are_labelled_demo() -> None:
    store = TrustStore.load(Path("/nonexistent-trust-store"))
    assert len(store.demo) == 3 and all(k.demo for k in store.demo.values())


def test_admission_runs_unsigned_only_when_allowed(signed: Signed) -> None:
    strict, lax = Admission(signed.trust), Admission(signed.trust, allow_unsigned=True)
    signed.manifest.write_text("{not json")
    refused = _verify(signed)
    assert refused.status == "refused" and not lax.admits(refused)  # refused never runs
    signed.manifest.unlink()
    unsigned = _verify(signed)
    assert not strict.admits(unsigned) and lax.admits(unsigned)


def test_trust_cli_add_list_revoke(tmp_path: Path) -> None:
    pub = new_key(VENDOR, tmp_path / "k")
    store = tmp_path / "store"
    base = [sys.executable, "-m", "cloudapc.cli", "trust"]

    def run(*a: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([*base, *a, "--trust-dir", str(store)], capture_output=True,
                              text=True, timeout=60, env={**os.environ, "COLUMNS": "200"})

    assert run("add", str(tmp_path / "k" / f"{pub.key_id}.pub.json")).returncode == 0
    listed = run("list")
    assert pub.key_id in listed.stdout and "trusted" in listed.stdout
    assert run("revoke", pub.key_id).returncode == 0
    assert "REVOKED" in run("list").stdout
    bad = run("add", str(tmp_path / "nope.json"))
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1


def test_vendors_json_lists_every_installed_plugin() -> None:
    out = subprocess.run([sys.executable, "-m", "cloudapc.cli", "vendors", "--json"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    rows = {r["name"]: r for r in json.loads(out.stdout)}
    assert {"inverse", "lmpc", "nmpc"} <= set(rows)
    for r in rows.values():
        assert {"name", "distribution", "version", "key_id", "status", "reason"} <= set(r)
    assert rows["lmpc"]["status"] == "verified" and rows["lmpc"]["distribution"] == \
        "cloudapc-vendor-lmpc"
