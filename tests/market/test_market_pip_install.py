"""The vendor's path of docs/vendor-guide.md, for real: ``new-vendor``, make a key, ``sign`` the
plugin's source tree (built into its wheel and signed with its closure in one command); then the
site's: ``install`` refuses it until the site trusts the key, installs it into the plugin store,
``vendors`` sees it verified, the conformance kit admits it, and it competes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from fixture_dists import store_path


def _cli(python: Path, *args: str, cwd: Path,
         env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(python), "-m", "cloudapc.cli", *args], capture_output=True,
                          text=True, timeout=300, cwd=cwd, env=env)


def _tree(tmp_path: Path) -> Path:
    """The guide's plugin as a source tree, as ``new-vendor`` writes it."""
    tree = tmp_path / "guide"
    made = _cli(Path(sys.executable), "new-vendor", "guide", "--dir", str(tree), "--vendor",
                "Guide Vendor Ltd", cwd=tmp_path)
    assert made.returncode == 0, made.stderr
    return tree


def _wheel(tree: Path, tmp_path: Path) -> Path:
    wheels = tmp_path / "wheels"
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                            "--no-build-isolation", "--quiet", "-w", str(wheels), str(tree)],
                           capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stderr
    (wheel,) = wheels.glob("*.whl")
    return wheel


def _key(tmp_path: Path) -> Path:
    """A new key pair in tmp_path/keys, made through the CLI; the private key's path."""
    assert _cli(Path(sys.executable), "keys", "new", "--vendor", "Guide Vendor Ltd", "--out",
                str(tmp_path / "keys"), cwd=tmp_path).returncode == 0
    (key,) = (tmp_path / "keys").glob("*.key")
    return key


def _sign(path: Path, key: Path, tmp_path: Path, *more: str) -> str:
    signed = _cli(Path(sys.executable), "sign", str(path), "--key", str(key), "--vendor",
                  "Guide Vendor Ltd", *more, cwd=tmp_path)
    assert signed.returncode == 0, signed.stderr
    return signed.stdout


def test_sign_build_install_verify_compete(tmp_path: Path) -> None:
    tree = _tree(tmp_path)
    said = _sign(tree, _key(tmp_path), tmp_path, "--out", str(tmp_path / "dist"))
    (wheel,) = (tmp_path / "dist").glob("*.whl")
    assert f"signed {wheel}" in said and "requirement wheels not the platform's: none" in said
    python = Path(sys.executable)
    plugins = tmp_path / "plugins"
    env = {**os.environ, "CLOUDAPC_STORE": store_path(plugins)}  # installs go there

    store = tmp_path / "store"  # the site's trust store
    refused = _cli(python, "install", str(wheel), "--trust-dir", str(store), cwd=tmp_path,
                   env=env)
    assert refused.returncode == 2 and "refused: unknown key" in refused.stderr
    assert not plugins.exists() or not any(plugins.iterdir())
    (pub,) = (tmp_path / "keys").glob("*.pub.json")
    assert _cli(python, "trust", "add", str(pub), "--trust-dir", str(store),
                cwd=tmp_path, env=env).returncode == 0
    done = _cli(python, "install", str(wheel), "--trust-dir", str(store), cwd=tmp_path,
                env=env)
    assert done.returncode == 0, done.stderr
    rows = json.loads(_cli(python, "vendors", "--json", "--trust-dir", str(store),
                           cwd=tmp_path, env=env).stdout)
    guide = next(r for r in rows if r["name"] == "guide")
    assert (guide["status"], guide["distribution"], guide["version"]) == (
        "verified", "cloudapc-vendor-guide", "0.1.0")

    report = tmp_path / "r.json"
    ran = _cli(python, "compete", "--scenario",
               str(Path(__file__).resolve().parents[1] / "data" / "short.toml"), "--no-alone",
               "--controllers", "guide", "--trust-dir", str(store), "--json", str(report),
               cwd=tmp_path, env=env)
    assert ran.returncode == 0, ran.stderr
    result = json.loads(report.read_text())
    assert result["controllers"] == ["local-pi", "guide"]
    assert result["signatures"]["guide"]["status"] == "verified"
    assert result["hosting"]["guide"] == "sandboxed" and result["refused"] == {}
    assert result["conformance"]["guide"].startswith("checked now"), result["conformance"]
    assert "admission: running the conformance kit's hard checks on guide" in ran.stderr


def test_sign_a_built_wheel(tmp_path: Path) -> None:
    """``sign`` on a built wheel writes the manifest into its package and its line into the
    RECORD: pip still takes it as a sound wheel, the store installs it verified, and a file
    changed after install is caught at the next load."""
    import base64
    import csv
    import hashlib
    import io
    import zipfile

    from cloudapc.market.signing import MANIFEST_NAME
    from cloudapc.market.store import install
    from cloudapc.market.trust import TrustStore
    from cloudapc.market.verify import verify_folder

    wheel = _wheel(_tree(tmp_path), tmp_path)  # built unsigned, then the wheel is signed
    _sign(wheel, _key(tmp_path), tmp_path)
    member = f"cloudapc_vendor_guide/{MANIFEST_NAME}"
    with zipfile.ZipFile(wheel) as zf:
        body = zf.read(member)
        record = {r[0]: r for r in csv.reader(io.StringIO(
            zf.read("cloudapc_vendor_guide-0.1.0.dist-info/RECORD").decode())) if r}
    digest = base64.urlsafe_b64encode(hashlib.sha256(body).digest()).rstrip(b"=").decode()
    assert record[member][1:] == [f"sha256={digest}", str(len(body))]
    done = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet",
                           "--target", str(tmp_path / "pip"), str(wheel)], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr  # pip checks a wheel's RECORD as it installs it

    trust = TrustStore.load(tmp_path / "trust", include_demo=False)
    (pub,) = (tmp_path / "keys").glob("*.pub.json")
    trust.add(pub)
    folder = install(str(wheel), trust, root=tmp_path / "store").folder

    def verdict() -> str:
        v = verify_folder(folder, "cloudapc_vendor_guide", "cloudapc-vendor-guide", "0.1.0",
                          trust.trusted, trust.revoked)
        return "ok" if v.ok else v.reason

    assert verdict() == "ok"
    source = folder / "cloudapc_vendor_guide" / "__init__.py"
    source.write_text(source.read_text() + "\nEVIL = True\n")
    assert verdict() == "file cloudapc_vendor_guide/__init__.py was changed"
