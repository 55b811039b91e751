"""Session fixtures of the conformance-kit tests: the fixture plugins installed once into one
plugin store, and every full kit run the selected tests need, made once, two at a
time (a full run is 9 sandbox starts; the machine has two cores).

The store is put first on ``CLOUDAPC_STORE`` for each test of this directory only (and taken off
again), so that ``cloudapc.conformance.kit.resolve(name)`` finds the fixtures here while the rest
of the suite never sees them; subprocesses get it the same way.
"""

from __future__ import annotations

import contextlib
import functools
import os
import shutil
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor

import pytest
from conformance_support import (
    BROKEN,
    GATED,
    PLUGINS,
    REFERENCE,
    TAME,
    EscapeTrap,
    KitRun,
    Site,
    cli_kit,
    from_report,
    subprocess_env,
)
from fixture_dists import install_dists, store_path

from cloudapc.conformance import resolve, run_kit
from cloudapc.market.trust import Admission

#: how many kit runs at once
WORKERS = 2


@pytest.fixture(scope="session")
def kit_site(tmp_path_factory: pytest.TempPathFactory) -> Site:
    """Copy ``plugins/`` (pip builds in the source tree) and install every distribution in it
    into a plugin store of the tests' own."""
    work = tmp_path_factory.mktemp("kit")
    src = work / "src"
    shutil.copytree(PLUGINS, src, ignore=shutil.ignore_patterns("build", "*.egg-info",
                                                                "__pycache__"))
    target = work / "site"
    trust_dir = work / "trust"
    trust_dir.mkdir()
    install_dists(src, target, work)
    return Site(target, work, trust_dir, subprocess_env(target, trust_dir))


@pytest.fixture(scope="session")
def escape_trap(kit_site: Site) -> Iterator[EscapeTrap]:
    """The listener and the file an escape of ``kitfix-escape`` would reach, set before any
    kit run."""
    (folder,) = kit_site.target.glob("*/kitfix_escape")  # the package, in its store folder
    trap = EscapeTrap(folder)
    yield trap
    trap.close()


@pytest.fixture(autouse=True)
def fixtures_on_path(kit_site: Site, monkeypatch: pytest.MonkeyPatch) -> Site:
    """The fixtures' store seen first, for this test only."""
    monkeypatch.setenv("CLOUDAPC_STORE", store_path(kit_site.target))
    return kit_site


@pytest.fixture
def admission(kit_site: Site) -> Admission:
    return kit_site.admission()


class KitRuns(dict[str, KitRun]):
    """Kit runs by plugin name; one a test did not announce is made when it is asked for."""

    def __init__(self, jobs: dict[str, Callable[[], KitRun]], site: Site) -> None:
        super().__init__()
        self.jobs, self.site = jobs, site

    def __missing__(self, name: str) -> KitRun:
        with _on_path(self.site):
            self[name] = self.jobs[name]()
        return self[name]


@contextlib.contextmanager
def _on_path(site: Site) -> Iterator[None]:
    before = os.environ.get("CLOUDAPC_STORE")
    os.environ["CLOUDAPC_STORE"] = store_path(site.target)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("CLOUDAPC_STORE", None)
        else:
            os.environ["CLOUDAPC_STORE"] = before


def _wanted(session: pytest.Session, param: str) -> list[str]:
    names: dict[str, None] = {}
    for item in session.items:
        callspec = getattr(item, "callspec", None)
        if callspec is not None and param in callspec.params:
            names[callspec.params[param]] = None
    return list(names)


@pytest.fixture(scope="session")
def kit_runs(request: pytest.FixtureRequest, kit_site: Site, escape_trap: EscapeTrap
             ) -> KitRuns:
    """Every full run the selected tests ask for, by the name of the plugin: the broken and the
    gated fixtures and their tame twins (parameters ``broken``, ``gated``, ``tame``) through
    ``cloudapc-conformance NAME --json``, every check; the reference vendors (parameter
    ``reference``) through ``run_kit`` in process, hard checks."""
    cwd = kit_site.work / "cwd"
    cwd.mkdir(exist_ok=True)

    def cli(name: str) -> KitRun:
        return cli_kit([name], kit_site.env, cwd)

    def in_process(name: str) -> KitRun:
        t0 = time.monotonic()
        report = run_kit(resolve(name), kind="hard", admission=kit_site.admission())
        return from_report(report, time.monotonic() - t0)

    jobs: dict[str, Callable[[], KitRun]] = {}
    for name in [*BROKEN, *GATED, *TAME]:
        jobs[name] = functools.partial(cli, name)
    for name in REFERENCE:
        jobs[name] = functools.partial(in_process, name)
    runs = KitRuns(jobs, kit_site)
    # the longest runs first
    wanted = [n for param in ("reference", "gated", "tame", "broken")
              for n in _wanted(request.session, param) if n in jobs]
    with _on_path(kit_site), ThreadPoolExecutor(WORKERS) as pool:
        futures = {name: pool.submit(jobs[name]) for name in wanted}
        runs.update({name: f.result() for name, f in futures.items()})
    return runs
