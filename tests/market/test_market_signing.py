"""Keys, signed manifests and their verification: every refusal reason, on source trees and on
installed (pip, not editable) distributions, and the reference vendors' demo signatures."""

from __future__ import annotations

import base64
import json
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from cloudapc.market import find_plugin
from cloudapc.market.signing import (
    MANIFEST_NAME,
    PAYLOAD_TYPE,
    Envelope,
    load_private,
    new_key,
    pae,
    sign_tree,
    source_tree,
    verify,
)
from cloudapc.market.trust import Admission, TrustStore, check_plugin

ROOT = Path(__file__).resolve().parents[2]
VENDOR = "Test Vendor Ltd"


@pytest.fixture()
def signed(tmp_path: Path):  # type: ignore[no-untyped-def]
    """A copy of the inverse vendor's source tree signed with a fresh key, and a store trusting
    that key (no demo keys)."""
    tree = tmp_path / "inverse"
    shutil.copytree(ROOT / "vendor_plugins" / "inverse", tree,
                    ignore=shutil.ignore_patterns("*.egg-info", "build", "__pycache__",
                                                  MANIFEST_NAME))
    keys = tmp_path / "keys"
    pub = new_key(VENDOR, keys)
    store = TrustStore.load(tmp_path / "store", include_demo=False)
    store.add(keys / f"{pub.key_id}.pub.json")
    sign_tree(tree, load_private(keys / f"{pub.key_id}.key"), VENDOR)
    _, _, _, package = source_tree(tree)
    return tree, package, store, pub


def _verify(package: Path, store: TrustStore, dist: str = "cloudapc-vendor-inverse",
            version: str = "0.1.0", **kw):  # type: ignore[no-untyped-def]
    return verify(package, dist, version, store.trusted, store.revoked, **kw)


def test_private_key_is_0600_and_never_printed(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "cloudapc.cli", "keys", "new", "--vendor", VENDOR,
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    (secret,) = tmp_path.glob("*.key")
    assert stat.S_IMODE(secret.stat().st_mode) == 0o600
    assert "PRIVATE" not in out.stdout and secret.read_text() not in out.stdout
    pub = json.loads(next(tmp_path.glob("*.pub.json")).read_text())
    assert secret.stem == pub["key_id"] and pub["vendor"] == VENDOR and pub["demo"] is False


def test_signed_source_tree_verifies(signed) -> None:  # type: ignore[no-untyped-def]
    _, package, store, pub = signed
    v = _verify(package, store)
    assert (v.status, v.key_id, v.vendor) == ("verified", pub.key_id, VENDOR)


def test_no_manifest_is_unsigned(signed) -> None:  # type: ignore[no-untyped-def]
    _, package, store, _ = signed
    (package / MANIFEST_NAME).unlink()
    v = _verify(package, store)
    assert v.status == "unsigned" and "no cloudapc-manifest.json" in v.reason


def _envelope(package: Path) -> dict:  # type: ignore[type-arg]
    return json.loads((package / MANIFEST_NAME).read_text())


def _write(package: Path, env: dict) -> None:  # type: ignore[type-arg]
    (package / MANIFEST_NAME).write_text(json.dumps(env))


def test_bad_signature(signed) -> None:  # type: ignore[no-untyped-def]
    _, package, store, _ = signed
    env = _envelope(package)
    sig = bytearray(base64.b64decode(env["signatures"][0]["sig"]))
    sig[0] ^= 1
    env["signatures"][0]["sig"] = base64.b64encode(bytes(sig)).decode()
    _write(package, env)
    assert _verify(package, store).reason == "bad signature"


def test_payload_changed_after_signing_is_a_bad_signature(signed) -> None:  # type: ignore[no-untyped-def]
    _, package, store, _ = signed
    env = _envelope(package)
    payload = json.loads(base64.b64decode(env["payload"]))
    payload["version"] = "9.9.9"
    env["payload"] = base64.b64encode(json.dumps(payload).encode()).decode()
    _write(package, env)
    assert _verify(package, store, version="9.9.9").reason == "bad signature"


def test_signature_cannot_pass_as_another_document_type(signed) -> None:  # type: ignore[no-untyped-def]
    """DSSE: the signature covers the type too. Relabelled, the envelope is refused, and the
    same bytes under another type do not verify against the signature."""
    _, package, store, pub = signed
    env = _envelope(package)
    env["payloadType"] = "application/vnd.other+json"
    _write(package, env)
    assert "not a manifest" in _verify(package, store).reason
    payload = base64.b64decode(env["payload"])
    assert pae(PAYLOAD_TYPE, payload) != pae("application/vnd.other+json", payload)


def test_unknown_key(signed, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _, package, _, pub = signed
    empty = TrustStore.load(tmp_path / "other", include_demo=False)
    v = _verify(package, empty)
    assert v.status == "refused" and v.reason.startswith(f"unknown key {pub.key_id}")


def test_revoked_key(signed) -> None:  # type: ignore[no-untyped-def]
    _, package, store, pub = signed
    store.revoke(pub.key_id)
    reloaded = TrustStore.load(store.path, include_demo=False)  # revocation is persisted
    assert _verify(package, reloaded).reason == f"key {pub.key_id} is revoked"


def test_expired_manifest(signed, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    tree, package, store, pub = signed
    sign_tree(tree, load_private(tmp_path / "keys" / f"{pub.key_id}.key"), VENDOR,
              valid_days=-1)
    assert "expired" in _verify(package, store).reason


def test_changed_missing_and_added_files(signed) -> None:  # type: ignore[no-untyped-def]
    _, package, store, _ = signed
    init = package / "__init__.py"
    original = init.read_text()
    init.write_text(original + "\n# tampered\n")
    assert _verify(package, store).reason == "file __init__.py was changed"
    init.unlink()
    assert _verify(package, store).reason == "file __init__.py is missing"
    init.write_text(original)
    (package / "extra.py").write_text("import os\n")
    assert _verify(package, store).reason == "file extra.py was added"
    (package / "extra.py").unlink()
    (package / "__pycache__").mkdir()
    (package / "__pycache__" / "x.cpython-311.pyc").write_bytes(b"cache")
    assert _verify(package, store).ok  # bytecode caches are not the vendor's files


def test_manifest_for_another_distribution_or_version(signed) -> None:  # type: ignore[no-untyped-def]
    _, package, store, _ = signed
    assert "not cloudapc-vendor-lmpc 0.1.0" in _verify(package, store,
                                                       dist="cloudapc-vendor-lmpc").reason
    assert "not cloudapc-vendor-inverse 0.2.0" in _verify(package, store, version="0.2.0").reason


def test_malformed_manifest(signed) -> None:  # type: ignore[no-untyped-def]
    _, package, store, _ = signed
    (package / MANIFEST_NAME).write_text("{not json")
    assert _verify(package, store).reason.startswith("malformed manifest")


def test_tampering_is_caught_after_pip_install(signed, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Installed for real (a wheel built and installed by pip into a target folder)."""
    tree, _, store, _ = signed
    target = tmp_path / "site"
    done = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet",
                           "--no-build-isolation", "--target", str(target), str(tree)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    installed = target / "cloudapc_vendor_inverse"
    assert (installed / MANIFEST_NAME).is_file()  # the manifest travels in the package
    assert _verify(installed, store).ok
    with (installed / "__init__.py").open("a") as f:
        f.write("\nGAIN = 1e6\n")
    assert _verify(installed, store).reason == "file __init__.py was changed"
    (installed / "__init__.py").write_text((tree / "src" / "cloudapc_vendor_inverse" /
                                           "__init__.py").read_text())
    (installed / "backdoor.py").write_text("")
    assert _verify(installed, store).reason == "file backdoor.py was added"
    (installed / "backdoor.py").unlink()
    assert _verify(installed, store).ok
    (installed / "__init__.py").rename(installed / "moved.txt")
    assert _verify(installed, store).reason.startswith("file __init__.py is missing")
    (installed / "moved.txt").rename(installed / "__init__.py")
    assert "not cloudapc-vendor-inverse 0.2.0" in _verify(installed, store,
                                                         version="0.2.0").reason
    other = TrustStore.load(tmp_path / "nobody", include_demo=False)
    assert _verify(installed, other).reason.startswith("unknown key")
    store.revoke(next(iter(store.keys)))
    assert _verify(installed, store).reason.endswith("is revoked")


@pytest.mark.parametrize("name", ["inverse", "lmpc", "nmpc"])
def test_reference_vendors_are_signed_with_their_demo_keys(name: str) -> None:
    """A reference vendor's code changed without a new signature fails here, with the command
    to re-sign it."""
    store = TrustStore.load(Path("/nonexistent-trust-store"))  # demo keys only
    vendor = json.loads(next((ROOT / "vendor_plugins" / "demo_keys" / name).glob("*.pub.json"))
                        .read_text())["vendor"]
    dist, version, _, package = source_tree(ROOT / "vendor_plugins" / name)
    resign = (f'cloudapc-market sign vendor_plugins/{name} --key '
              f'vendor_plugins/demo_keys/{name}/*.key --vendor "{vendor}" --days 3650')
    v = verify(package, dist, version, store.trusted, store.revoked)
    assert v.ok, f"{name}: {v.reason}; re-sign with: {resign}"
    installed = check_plugin(find_plugin(name), store).verdict
    assert installed.ok, (f"the installed {name} does not verify ({installed.reason}): "
                          f"re-sign with {resign} and reinstall it")


def test_demo_keys_are_labelled_demo() -> None:
    store = TrustStore.load(Path("/nonexistent-trust-store"))
    assert len(store.demo) == 3 and all(k.demo for k in store.demo.values())


def test_admission_runs_unsigned_only_when_allowed(signed) -> None:  # type: ignore[no-untyped-def]
    _, package, store, _ = signed
    (package / MANIFEST_NAME).unlink()
    strict, lax = Admission(store), Admission(store, allow_unsigned=True)
    v = _verify(package, store)
    assert not strict.admits(v) and lax.admits(v)
    sign_bad = _envelope_bad(package)
    assert sign_bad.status == "refused" and not lax.admits(sign_bad)  # refused never runs


def _envelope_bad(package: Path):  # type: ignore[no-untyped-def]
    (package / MANIFEST_NAME).write_text("{not json")
    return verify(package, "x", "0", {}, set())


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


def test_envelope_is_strict(signed) -> None:  # type: ignore[no-untyped-def]
    _, package, _, _ = signed
    env = _envelope(package)
    env["extra"] = 1
    with pytest.raises(ValueError):
        Envelope.model_validate(env)
