"""What a vendor signed is what competes (issue 25): a plugin with a requirement the platform
does not ship installs, verifies and competes, the requirement loaded in its sandbox; and an
attacker in the store (lmpc's entry points edited after install to claim ``nmpc`` too) is refused
at load, the genuine nmpc runs, and the honest vendors' figures are those of a competition
without the attacker. Each ``compete`` runs in a subprocess on the short scenario."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

from hand_wheels import hold_source, lib_wheel, make_wheel

from cloudapc.market.discovery import stored
from cloudapc.market.shipping import sign
from cloudapc.market.signing import load_private, new_key
from cloudapc.market.store import install
from cloudapc.market.trust import TrustStore

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "tests" / "data" / "short.toml"
VENDOR = "Tuned Vendor Ltd"

# the plugin's module uses its requirement at import: no requirement, no controller
USES_TUNING = '''
import store_tuning
Hold.info = ControllerInfo(name="tuned", version=store_tuning.VERSION, vendor="Tuned Vendor Ltd",
                           price=0.0, bandwidth=10.0)
'''


def _compete(tmp_path: Path, store: Path, *args: str, trust: Path | None = None
             ) -> dict[str, Any]:
    report = tmp_path / f"report-{len(list(tmp_path.glob('report-*')))}.json"
    env = {**os.environ, "CLOUDAPC_STORE": str(store)}
    if trust is not None:
        env["CLOUDAPC_TRUST_DIR"] = str(trust)
    done = subprocess.run([sys.executable, "-m", "cloudapc.cli", "compete", "--scenario",
                           str(SHORT), "--no-ledger", "--skip-conformance", "--json",
                           str(report), *args], capture_output=True, text=True, timeout=600,
                          env=env, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(report.read_text())


def test_a_signed_plugin_with_a_requirement_the_platform_lacks_competes(tmp_path: Path) -> None:
    pub = new_key(VENDOR, tmp_path / "keys")
    trust = TrustStore.load(tmp_path / "trust", include_demo=False)
    trust.add(tmp_path / "keys" / f"{pub.key_id}.pub.json")
    house = tmp_path / "house"
    lib_wheel(house, "tuning", version="2.5",
              files={"store_tuning/__init__.py": "VERSION = '2.5-tuned'\n"})
    plugin = make_wheel(tmp_path / "dist", "tuned", requires=("store-tuning>=2",),
                        source=hold_source("tuned", vendor=VENDOR, extra=USES_TUNING))
    sign(plugin, load_private(tmp_path / "keys" / f"{pub.key_id}.key"), VENDOR,
         index=["--no-index", "--find-links", str(house)])
    store = tmp_path / "store"
    install(str(plugin), trust, root=store, index=["--find-links", str(plugin.parent),
                                                   "--no-index"])
    result = _compete(tmp_path, store, "--controllers", "tuned", "--no-alone",
                      trust=tmp_path / "trust")
    assert result["controllers"] == ["local-pi", "tuned"] and result["refused"] == {}
    assert result["signatures"]["tuned"]["status"] == "verified"
    assert result["signatures"]["tuned"]["vendor"] == VENDOR
    assert result["hosting"]["tuned"] == "sandboxed"
    assert not [v for v in result["verdicts"] if v["controller"] == "tuned"]


def _figures(result: dict[str, Any], names: list[str]) -> dict[str, Any]:
    """Every figure of the platform's run and each controller's run alone, and each horizon's
    scores and winner (the logs, paths of this run's own, left out)."""
    return {"platform": result["platform"],
            "alone": {n: {k: v for k, v in result["alone"][n].items() if k != "logs"}
                      for n in names},
            "horizons": [(h["winner"], {n: h["scores"][n] for n in names})
                         for h in result["horizons"]]}


def test_an_attacker_refused_at_load_changes_no_honest_figure(tmp_path: Path) -> None:
    """lmpc's store folder gets one more entry point, ``nmpc``, after install: before, this
    installed as verified and knocked the genuine nmpc out ("2 verified plugins claim one
    name"). Now lmpc's folder no longer verifies, so both its names are refused, the genuine
    nmpc runs, and every figure of the others is the same as in a store without lmpc."""
    reference = {s.distribution: s.folder for s in stored()}
    clean, attacked = tmp_path / "clean", tmp_path / "attacked"
    for dist in ("cloudapc-vendor-inverse", "cloudapc-vendor-nmpc"):
        for root in (clean, attacked):
            shutil.copytree(reference[dist], root / reference[dist].name)
    lmpc = attacked / reference["cloudapc-vendor-lmpc"].name
    shutil.copytree(reference["cloudapc-vendor-lmpc"], lmpc)
    eps = lmpc / "cloudapc_vendor_lmpc-0.1.0.dist-info" / "entry_points.txt"
    eps.write_text(eps.read_text() + "nmpc = cloudapc_vendor_lmpc\n")

    before = {p: p.read_bytes() for p in attacked.rglob("*") if p.is_file()}
    hit = _compete(tmp_path, attacked)
    assert {p: p.read_bytes() for p in attacked.rglob("*") if p.is_file()} == before
    assert hit["controllers"] == ["local-pi", "inverse", "nmpc"]
    refusal = hit["refused"]["lmpc"]
    assert "entry point 'nmpc' (cloudapc.controllers = cloudapc_vendor_lmpc) is not in the " \
           "signed manifest" in refusal, refusal
    assert hit["signatures"]["nmpc"]["status"] == "verified"
    assert hit["signatures"]["nmpc"]["vendor"] == "Reference Nonlinear MPC Ltd"

    calm = _compete(tmp_path, clean)
    assert calm["controllers"] == hit["controllers"] and calm["refused"] == {}
    names = ["local-pi", "inverse", "nmpc"]
    assert _figures(hit, names) == _figures(calm, names)
