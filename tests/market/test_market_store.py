"""The plugin store (issue 13): ``cloudapc-market install`` checks a vendor's wheel before
anything of it is written, installs it apart from the platform's environment, one folder per
vendor version, its requirements resolved against the platform's without replacing any.

Wheels are made by hand (``market_support``), file by file, so that each carries exactly the one
thing under test: a ``.pth``, a console script named like a platform command, data files, a
second package. The requirement wheels and the signed closure: ``test_market_closure.py``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
from hand_wheels import lib_wheel, make_wheel
from market_support import environment

from cloudapc.market.discovery import (
    ENV,
    StoreLocationError,
    check_location,
    installed_plugins,
    stored,
)
from cloudapc.market.registry import registry
from cloudapc.market.store import StoreError, install, install_all, uninstall
from cloudapc.market.trust import TrustStore
from cloudapc.market.wheels import plugin_wheel, taken_names


@pytest.fixture
def trust(tmp_path: Path) -> TrustStore:
    return TrustStore.load(tmp_path / "trust")


@pytest.fixture
def store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    root = tmp_path / "store"
    monkeypatch.setenv("CLOUDAPC_STORE", str(root))
    return root


@pytest.mark.parametrize(("what", "extra", "scripts", "said"), [
    ("a .pth at the root", {"evil.pth": "import os; os.system('touch /tmp/pwned')\n"}, None,
     "it carries evil.pth, outside its package"),
    ("a console script named like the kit", None,
     {"cloudapc-conformance": "store_held:forged"}, "console script 'cloudapc-conformance'"),
    ("data files", {"store_held-1.0.data/scripts/run": "#!/bin/sh\n"}, None,
     "it carries store_held-1.0.data/scripts/run"),
    ("a second top-level package", {"numpy/__init__.py": "# shadows numpy\n"}, None,
     "it carries numpy/__init__.py"),
    ("a top-level module", {"sitecustomize.py": "print('hi')\n"}, None,
     "it carries sitecustomize.py"),
])
def test_a_wheel_with_anything_besides_its_package_is_refused_before_anything_is_written(
        tmp_path: Path, trust: TrustStore, store: Path, what: str, extra: dict[str, str] | None,
        scripts: dict[str, str] | None, said: str) -> None:
    wheel = make_wheel(tmp_path / "w", extra=extra, scripts=scripts)
    before = environment()
    with pytest.raises(StoreError) as err:
        install(str(wheel), trust, allow_unsigned=True)
    assert said in str(err.value) and "\n" not in str(err.value), what
    assert not store.exists() or not any(store.iterdir())
    assert environment() == before


def test_an_sdist_or_a_source_tree_is_refused_no_build_code_runs(tmp_path: Path,
                                                                trust: TrustStore,
                                                                store: Path) -> None:
    tree = tmp_path / "tree"
    tree.mkdir()
    marker = tmp_path / "built"
    (tree / "setup.py").write_text(f"open({str(marker)!r}, 'w').write('ran')\n")
    sdist = tmp_path / "store_held-1.0.tar.gz"
    sdist.write_bytes(b"not read")
    before = environment()
    for what in (tree, sdist):
        with pytest.raises(StoreError, match="only wheels are installed"):
            install(str(what), trust, allow_unsigned=True)
    assert not marker.exists() and not store.exists()
    assert environment() == before


def test_an_unsigned_wheel_only_under_the_development_flag(tmp_path: Path, trust: TrustStore,
                                                           store: Path) -> None:
    wheel = make_wheel(tmp_path / "w")
    with pytest.raises(StoreError, match=r"unsigned: .*--allow-unsigned installs it"):
        install(str(wheel), trust)
    assert not store.exists() or not any(store.iterdir())
    s = install(str(wheel), trust, allow_unsigned=True)
    assert s.folder == store / "store-held-1.0"
    assert sorted(p.name for p in s.folder.iterdir()) == [
        ".cloudapc-store", "store_held", "store_held-1.0.dist-info"]


def test_a_stored_plugin_is_found_there_and_nowhere_else(tmp_path: Path, trust: TrustStore,
                                                         store: Path) -> None:
    before = environment()
    install(str(make_wheel(tmp_path / "w")), trust, allow_unsigned=True)
    assert environment() == before  # nothing of it in the platform's environment
    (held,) = [p for p in installed_plugins() if p.name == "held"]
    assert held.home == str(store / "store-held-1.0") and held.distribution == "store-held"
    assert registry(trust).get("held") == held
    with pytest.raises(ModuleNotFoundError):
        __import__("store_held")  # not on the platform's path


def test_a_new_version_has_its_own_folder_and_uninstall_removes_them(
        tmp_path: Path, trust: TrustStore, store: Path) -> None:
    install(str(make_wheel(tmp_path / "a", version="1.0")), trust, allow_unsigned=True)
    install(str(make_wheel(tmp_path / "b", version="1.1")), trust, allow_unsigned=True)
    assert [(s.distribution, s.version) for s in stored()] == [
        ("store-held", "1.0"), ("store-held", "1.1")]
    assert uninstall("held", "1.0") == [store / "store-held-1.0"]
    assert uninstall("store-held") == [store / "store-held-1.1"]
    assert stored() == []


def test_requirements_are_met_by_the_platform_or_installed_beside_never_replaced(
        tmp_path: Path, trust: TrustStore, store: Path) -> None:
    import numpy

    lib = lib_wheel(tmp_path / "index")
    index = ["--no-index", "--find-links", str(lib.parent)]
    ok = make_wheel(tmp_path / "w1", requires=(f"numpy=={numpy.__version__}", "store-lib"))
    s = install(str(ok), trust, allow_unsigned=True, index=index)
    names = sorted(p.name for p in s.folder.iterdir())
    assert "store_lib" in names and not any(n.startswith("numpy") for n in names)
    clash = make_wheel(tmp_path / "w2", "clash", requires=("numpy<1",))
    before = environment()
    with pytest.raises(StoreError, match=r"needs numpy<1, and the platform has numpy "):
        install(str(clash), trust, allow_unsigned=True, index=index)
    assert environment() == before and not (store / "store-clash-1.0").exists()


def test_several_wheels_at_once_each_in_its_own_folder_with_its_own_requirements_only(
        tmp_path: Path, trust: TrustStore, store: Path) -> None:
    lib = lib_wheel(tmp_path / "index")
    needs = make_wheel(tmp_path / "a", "needs", requires=("store-lib",))
    plain = make_wheel(tmp_path / "b", "plain")
    bad = make_wheel(tmp_path / "c", "bad", extra={"evil.pth": "import os\n"})
    with pytest.raises(StoreError, match="evil.pth"):  # one refusal: none of them is written
        install_all([str(needs), str(plain), str(bad)], trust, allow_unsigned=True)
    assert not store.exists() or not any(store.iterdir())
    done = install_all([str(needs), str(plain)], trust, allow_unsigned=True,
                       index=["--no-index", "--find-links", str(lib.parent)])
    assert [s.folder.name for s in done] == ["store-needs-1.0", "store-plain-1.0"]
    assert "store_lib" in {p.name for p in done[0].folder.iterdir()}
    assert sorted(p.name for p in done[1].folder.iterdir()) == [
        ".cloudapc-store", "store_plain", "store_plain-1.0.dist-info"]
    assert sorted(p.name for p in store.iterdir()) == ["store-needs-1.0", "store-plain-1.0"]


def test_entry_point_names_follow_the_platforms_rules(tmp_path: Path, trust: TrustStore,
                                                      store: Path) -> None:
    for name, said in (("local-pi", "is the site's own"), ("lm\u0440c", "is not ASCII")):
        wheel = make_wheel(tmp_path / name, name, dist="store-odd")
        with pytest.raises(StoreError, match=said):
            install(str(wheel), trust, allow_unsigned=True)
    w, package = plugin_wheel(make_wheel(tmp_path / "ok"), taken_names())
    assert (w.entry_points, package) == ((("cloudapc.controllers", "held", "store_held"),),
                                         "store_held")


def _cli(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cloudapc.cli", *args], capture_output=True,
                          text=True, timeout=300, env=env)


def test_the_commands_install_list_uninstall_in_one_line_each(tmp_path: Path) -> None:
    env = {**os.environ, "CLOUDAPC_TRUST_DIR": str(tmp_path / "trust"), "COLUMNS": "200"}
    store = tmp_path / "store"
    wheel = make_wheel(tmp_path / "w")
    refused = _cli("install", str(wheel), "--store", str(store), env=env)
    assert refused.returncode == 2
    assert refused.stderr.startswith("cloudapc-market: error: ") and \
        len(refused.stderr.strip().splitlines()) == 1 and "--allow-unsigned" in refused.stderr
    done = _cli("install", str(wheel), "--store", str(store), "--allow-unsigned", env=env)
    assert done.returncode == 0, done.stderr
    assert "installed store-held 1.0 (held)" in done.stdout
    listed = json.loads(_cli("list", "--json", "--store", str(store), env=env).stdout)
    assert [(r["plugins"], r["signature"]) for r in listed] == [(["held"], "unsigned")]
    gone = _cli("uninstall", "held", "--store", str(store), env=env)
    assert gone.returncode == 0 and "removed" in gone.stdout
    again = _cli("uninstall", "held", "--store", str(store), env=env)
    assert again.returncode == 2 and "nothing named 'held'" in again.stderr


def test_a_plugin_loaded_in_process_leaves_the_others_sandboxes_whole(tmp_path: Path) -> None:
    """``--in-process`` puts a stored plugin's folder on the platform's path; the sandboxes of
    the others must still start (the store is masked whole in them, never file by file inside
    the mask, which bwrap cannot make mount points in)."""
    code = (
        "from cloudapc.market import SandboxSession, SandboxSettings, find_plugin, "
        "load_controller\n"
        "from cloudapc.model import get_plant\n"
        "from cloudapc.model.spec import plant_spec\n"
        "from cloudapc.scenarios.schema import DEFAULT_W_E\n"
        "load_controller(find_plugin('lmpc'))\n"
        "m = get_plant('surge-tank')\n"
        "s = SandboxSession(find_plugin('inverse'), 2, SandboxSettings())\n"
        "s.start(plant_spec(m, DEFAULT_W_E[m.name]))\n"
        "s.close()\n"
        "print('started')\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path)
    assert done.returncode == 0 and "started" in done.stdout, done.stderr[-2000:]


def test_a_store_that_overlaps_the_platform_s_environment_is_refused(tmp_path: Path,
                                                                     trust: TrustStore) -> None:
    """A store in (or holding) the platform's site-packages or installation would put vendor
    code in the platform's environment, and a sandbox masking the store would mask the platform:
    refused in one line before anything is written; a folder of its own is taken."""
    site = sysconfig.get_paths()["purelib"]
    env = {**os.environ, "CLOUDAPC_TRUST_DIR": str(tmp_path / "trust")}
    wheel = make_wheel(tmp_path / "w")
    before = environment()
    for where in (site, os.path.join(site, "cloudapc-plugins"), sys.prefix, "/"):
        with pytest.raises(StoreLocationError, match="overlaps the platform's environment"):
            check_location(Path(where))
        done = _cli("install", str(wheel), "--allow-unsigned", env={**env, ENV: where})
        assert done.returncode == 2, done.stdout
        assert done.stderr.startswith("cloudapc-market: error: the plugin store ")
        assert len(done.stderr.strip().splitlines()) == 1, done.stderr
        assert f"${ENV}" in done.stderr
        listed = _cli("list", env={**env, ENV: where})
        assert listed.returncode == 2 and "overlaps" in listed.stderr
    assert not os.path.exists(os.path.join(site, "cloudapc-plugins"))
    assert environment() == before
    check_location(tmp_path / "store")  # a folder of its own
    assert install(str(wheel), trust, allow_unsigned=True, root=tmp_path / "store").version == "1.0"
