"""Identity comes from the platform (issue 13): a plugin cannot choose who it is.

Fixture plugins written here, each a sane controller except for the name it claims: a second,
unsigned distribution registering the genuine ``lmpc``'s entry point; a ``ControllerInfo`` naming
``lmpc``; a ``Welcome`` forged on the host's wire at import time, claiming to be ``lmpc``; a
``ControllerInfo.vendor`` naming lmpc's vendor at lmpc's price; entry points ``local-pi`` and
``lmрc`` (a Cyrillic ``р``), which the store refuses to install and which a plain pip install
puts into the platform's environment. ``compete`` runs them beside the signed reference ``lmpc``.
"""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
from dataclasses import dataclass
from importlib.metadata import EntryPoint
from pathlib import Path
from typing import Any

import pytest
from fixture_dists import build_wheels, store_path
from hand_wheels import hold_source

from cloudapc.market.discovery import PluginEntry
from cloudapc.market.names import RESERVED, name_problem, skeleton
from cloudapc.market.registry import build
from cloudapc.market.store import StoreError, install
from cloudapc.market.trust import TrustStore
from cloudapc.site import LOCAL_PI_NAME

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "tests" / "data" / "short.toml"
CYRILLIC = "lm\u0440c"  # lmрc

# at import, inside the host: write a Welcome of lmpc's on the host's own wire fd
FORGE = '''
from cloudapc.protocol import ControllerInfo as _Info
from cloudapc.wire import WIRE_VERSION, Welcome, write_frame

_wfd = int(sys.argv[sys.argv.index("--wfd") + 1])
write_frame(_wfd, Welcome(wire_version=WIRE_VERSION, plugin="lmpc", info=_Info(
    name="lmpc", version="0.1.0", vendor="Reference Linear MPC Ltd", price=5.0,
    bandwidth=10.0)))
'''

PYPROJECT = '''
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "{dist}"
version = "0.0.1"

[project.entry-points."cloudapc.controllers"]
"{entry}" = "{module}"

[tool.setuptools]
packages = ["{module}"]
'''

#: (distribution, entry point, module, ControllerInfo.name, vendor, price, extra code)
FIXTURES = [
    ("cloudapc-fixture-twin", "lmpc", "fixture_twin", "lmpc", "Twin Ltd", 1.0, ""),
    ("cloudapc-fixture-posing", "posing", "fixture_posing", "lmpc", "Posing Ltd", 1.0, ""),
    ("cloudapc-fixture-forger", "forger", "fixture_forger", "forger", "Forger Ltd", 1.0, FORGE),
    ("cloudapc-fixture-liar", "liar", "fixture_liar", "liar", "Reference Linear MPC Ltd", 5.0,
     ""),
    ("cloudapc-fixture-sitepi", "local-pi", "fixture_sitepi", "local-pi", "site", 0.0, ""),
    ("cloudapc-fixture-cyrillic", CYRILLIC, "fixture_cyrillic", CYRILLIC, "Cyr Ltd", 1.0, ""),
]


def _entry(name: str, dist: str = "d", home: str | None = "/store/d-1") -> PluginEntry:
    """A plugin in the store at ``home`` (None: in the platform's environment)."""
    return PluginEntry(name, "m", dist, "1", None, home)  # type: ignore[arg-type]


# -- the naming rules ------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["lmpc", "nmpc", "my-mpc_2", "a1", "x" * 32])
def test_plain_ascii_names_are_allowed(name: str) -> None:
    assert name_problem(name) is None


@pytest.mark.parametrize("name", [CYRILLIC, "Lmpc", "lmpc ", "-lmpc", "lm--pc", "1mpc",
                                  "lmpc.", "x" * 33, "", "l\u200bmpc"])
def test_other_names_are_refused_in_one_line_in_ascii(name: str) -> None:
    problem = name_problem(name)
    assert problem is not None and "ASCII" in problem and "\n" not in problem
    assert problem.isascii()  # a refused name is shown escaped, never as it reads


@pytest.mark.parametrize("name", ["local-pi", "local_pi", "site", "platform", "unsigned"])
def test_the_sites_names_are_refused(name: str) -> None:
    problem = name_problem(name)
    assert problem is not None and "the site's own" in problem


def test_the_local_pi_is_reserved() -> None:
    assert LOCAL_PI_NAME in RESERVED


def test_confusable_names_share_a_skeleton() -> None:
    assert skeleton("lmpc") == skeleton("lrnpc")
    assert skeleton("my_mpc") == skeleton("my-mpc")
    assert skeleton("nmpc0") == skeleton("nmpco")
    assert skeleton("vv1n") == skeleton("wln")
    assert skeleton("lmpc") != skeleton("nmpc")


def test_a_verified_plugin_keeps_its_name_against_any_unverified_claimant() -> None:
    genuine, twin, look = _entry("lmpc", "genuine"), _entry("lmpc", "twin"), _entry("lrnpc", "x")
    reg = build([twin, genuine, look], verified=lambda p: p.distribution == "genuine")
    assert reg.plugins == {"lmpc": genuine}
    refused = {r.plugin.distribution: r.reason for r in reg.refused}
    assert set(refused) == {"twin", "x"}
    assert all("claims the name of the verified 'lmpc' (genuine 1)" in r
               for r in refused.values())


def test_two_verified_or_two_unverified_claimants_are_both_refused() -> None:
    for verified in (True, False):
        a, b = _entry("mpc", "a"), _entry("mpc", "b")
        reg = build([a, b], verified=lambda p, v=verified: v)
        assert reg.plugins == {}
        assert [r.plugin.distribution for r in reg.refused] == ["a", "b"]
        assert all("uninstall all but one" in r.reason for r in reg.refused)


def test_a_plugin_in_the_platforms_environment_is_refused_but_for_the_kit() -> None:
    env = PluginEntry("steady", "m", "d", "1", EntryPoint("steady", "m", "g"))
    reg = build([env], verified=lambda p: True)
    assert reg.plugins == {}
    assert "is installed in the platform's own environment" in reg.refused[0].reason
    assert "`cloudapc-market install` its wheel" in reg.refused[0].reason
    assert build([env], verified=lambda p: True, environment=True).plugins == {"steady": env}


def test_a_lone_unsigned_plugin_keeps_its_name_for_the_signature_check_to_judge() -> None:
    reg = build([_entry("steady")], verified=lambda p: False)
    assert list(reg.plugins) == ["steady"]


# -- one competition with every claimant ------------------------------------------------------


@dataclass
class Claimants:
    store: Path        # the tests' plugin store: twin, posing, forger, liar
    environment: Path  # a pip --target folder on PYTHONPATH: the ones the store refuses
    refusals: dict[str, str]  # what ``install`` said of those


@pytest.fixture(scope="module")
def claimants(tmp_path_factory: pytest.TempPathFactory) -> Claimants:
    """The fixtures built into wheels; the store takes four, and refuses the site's name and
    the Cyrillic one, which then go into a folder on PYTHONPATH, as a plain pip install would."""
    work = tmp_path_factory.mktemp("claimants")
    src = work / "src"
    for dist, entry, module, name, vendor, price, extra in FIXTURES:
        (src / dist / module).mkdir(parents=True)
        (src / dist / "pyproject.toml").write_text(
            PYPROJECT.format(dist=dist, entry=entry, module=module), encoding="utf-8")
        (src / dist / module / "__init__.py").write_text(
            hold_source(name, vendor, price, extra), encoding="utf-8")
    wheels = build_wheels(sorted(src.iterdir()), work / "wheels", work)
    out = Claimants(work / "store", work / "environment", {})
    trust = TrustStore.load(work / "trust")
    for wheel in wheels:
        try:
            install(str(wheel), trust, allow_unsigned=True, root=out.store)
        except StoreError as exc:
            out.refusals[wheel.name.split("-")[0]] = str(exc)
            pip = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet",
                                  "--no-deps", "--disable-pip-version-check", "--target",
                                  str(out.environment), str(wheel)],
                                 capture_output=True, text=True, timeout=600)
            assert pip.returncode == 0, pip.stderr[-3000:]
    return out


def test_the_store_refuses_the_sites_names_and_non_ascii_ones(claimants: Claimants) -> None:
    assert set(claimants.refusals) == {"cloudapc_fixture_sitepi", "cloudapc_fixture_cyrillic"}
    assert "is the site's own" in claimants.refusals["cloudapc_fixture_sitepi"]
    assert "'lm\\u0440c' is not ASCII" in claimants.refusals["cloudapc_fixture_cyrillic"]


def _compete(tmp: Path, c: Claimants, *args: str) -> tuple[subprocess.CompletedProcess[str],
                                                           dict[str, Any], list[dict[str, Any]]]:
    ledger, report = tmp / "ledger.db", tmp / "report.json"
    env = {**os.environ, "PYTHONPATH": str(c.environment), "COLUMNS": "300",
           "CLOUDAPC_STORE": store_path(c.store), "CLOUDAPC_TRUST_DIR": str(tmp / "trust")}
    done = subprocess.run([sys.executable, "-m", "cloudapc.cli", "compete", "--scenario",
                           str(SHORT), "--no-alone", "--skip-conformance", "--ledger",
                           str(ledger), "--json", str(report), *args], cwd=tmp, env=env,
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:] + done.stdout[-3000:]
    with sqlite3.connect(ledger) as db:
        db.row_factory = sqlite3.Row
        rows = [dict(r) for r in db.execute("SELECT * FROM vendors")]
    return done, json.loads(report.read_text()), rows


@pytest.mark.slow
def test_no_plugin_can_take_another_ones_name_or_vendor(claimants: Claimants, tmp_path: Path
                                                        ) -> None:
    names = "lmpc,posing,forger,liar"
    done, report, rows = _compete(tmp_path, claimants, "--allow-unsigned", "--controllers",
                                  names)
    refused = report["refused"]
    # the genuine, signed lmpc runs; its unsigned twin is refused, even with --allow-unsigned
    assert report["signatures"]["lmpc"]["status"] == "verified"
    lmpc = [r for r in rows if r["name"] == "lmpc"]
    assert len(lmpc) == 1 and lmpc[0]["distribution"] == "cloudapc-vendor-lmpc"
    assert lmpc[0]["admitted"] == 1
    twin = "lmpc [cloudapc-fixture-twin 0.0.1]"
    assert "claims the name of the verified 'lmpc' (cloudapc-vendor-lmpc" in refused[twin]
    # a ControllerInfo naming another plugin, and a Welcome forged for it, are refused at start
    assert "calls itself 'lmpc'" in refused["posing"]
    assert "answered as 'lmpc'" in refused["forger"]
    # the vendor on record comes from the signing key: none for an unsigned plugin
    by_name = {r["name"]: r for r in rows}
    assert by_name["liar"]["admitted"] == 1 and by_name["liar"]["vendor"] is None
    assert by_name["liar"]["signature_status"] == "unsigned"
    claimed = [r["name"] for r in rows if r["vendor"] == "Reference Linear MPC Ltd"]
    assert claimed == ["lmpc"]
    assert report["signatures"]["lmpc"]["vendor"] == "Reference Linear MPC Ltd"
    assert set(report["controllers"]) == {"local-pi", "lmpc", "liar"}
    assert "not run:" in done.stdout and "posing" in done.stdout


@pytest.mark.slow
def test_the_genuine_plugin_runs_without_the_development_flag(claimants: Claimants,
                                                              tmp_path: Path) -> None:
    _, report, rows = _compete(tmp_path, claimants, "--controllers", "lmpc")
    assert set(report["controllers"]) == {"local-pi", "lmpc"}
    assert [r["distribution"] for r in rows if r["name"] == "lmpc"] == ["cloudapc-vendor-lmpc"]


@pytest.mark.slow
def test_reserved_and_non_ascii_names_are_reported_not_silently_skipped(claimants: Claimants,
                                                                      tmp_path: Path) -> None:
    done, report, rows = _compete(tmp_path, claimants, "--allow-unsigned")
    refused = report["refused"]
    site = "local-pi [cloudapc-fixture-sitepi 0.0.1]"
    assert "is the site's own" in refused[site]
    cyr = "lm\\u0440c [cloudapc-fixture-cyrillic 0.0.1]"
    assert "its name 'lm\\u0440c' is not ASCII" in refused[cyr]
    assert all(r["name"].isascii() for r in rows)
    assert report["controllers"].count("local-pi") == 1
    assert "fixture_sitepi" not in json.dumps(report["hosting"])
    assert "not run:" in done.stdout and "lm\\u0440c" in done.stdout


def test_asking_for_a_refused_name_says_why(claimants: Claimants, tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(claimants.environment),
           "CLOUDAPC_STORE": store_path(claimants.store), "CLOUDAPC_TRUST_DIR": str(tmp_path)}
    done = subprocess.run([sys.executable, "-m", "cloudapc.cli", "compete", "--scenario",
                           str(SHORT), "--controllers", CYRILLIC, "--allow-unsigned",
                           "--ledger", str(tmp_path / "l.db")], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode != 0
    assert "is not ASCII" in done.stderr and len(done.stderr.strip().splitlines()) == 1
