"""Fixtures shared across the suite: competitions are slow, so each runs once per session.

Also which tests are ``slow`` (the fast lane is ``pytest -m "not slow"``; CI runs them all) and
which run on one pytest-xdist worker together (``--dist loadgroup``).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from cloudapc.market import installed_plugins
from cloudapc.runtime import Competition, compete
from cloudapc.scenarios import load_scenario

DATA = Path(__file__).parent / "data"
REFERENCE_VENDORS = ("cloudapc-vendor-inverse", "cloudapc-vendor-lmpc", "cloudapc-vendor-nmpc")


def _reference_vendors_importable() -> None:
    """The reference vendors' code importable by the tests that exercise it in process
    (tests/vendors, tests/sdk, tests/scaling): their folders in the site's plugin store, after
    the platform's own path, as ``compete --in-process`` puts them, writing no bytecode there
    (a ``__pycache__`` in a store folder is a file the signature does not name: refused)."""
    sys.dont_write_bytecode = True
    for p in installed_plugins():
        if p.home is not None and p.distribution in REFERENCE_VENDORS and p.home not in sys.path:
            sys.path.append(p.home)


_reference_vendors_importable()

#: Session or module fixtures that cost a whole competition, a conformance kit run or a fixture
#: install: every test that uses one is slow (it pays for it when it runs first).
SLOW_FIXTURES = frozenset({
    "case_study", "setpoint_changes",              # tests/conftest.py
    "kit_runs",                                    # tests/conformance/conftest.py
    "hostile_run", "probed", "write_run", "read_run",  # tests/sandbox/test_sandbox_hostile.py
    "fresh",                                       # tests/runtime/test_runtime_golden.py
    "both",                                        # tests/scaling/test_scaling_invariance.py
    "calibrated",                                  # tests/selector/test_selector_calibration.py
    "two_hours",                                   # tests/site/conftest.py
})

#: Tests (node ids, or a prefix ending in ``::`` or ``/``) slower than the threshold by
#: themselves: over 10 s in a serial run with ``--durations=60`` on the 2-core machine while it
#: was loaded by other work (about 3 s and more on a quiet one); mostly a ``compete`` or the
#: conformance kit in a subprocess. Re-measure with ``pytest -p no:xdist --durations=60``.
SLOW_TESTS = (
    "tests/cli/test_cli_compete.py::",
    "tests/sandbox/",
    "tests/market/test_market_admission.py::",
    "tests/market/test_market_pip_install.py::",
    "tests/market/test_market_signing.py::test_trust_cli_add_list_revoke",
    "tests/market/test_market_signing.py::test_tampering_is_caught_after_pip_install",
    "tests/predict/test_predict_cli.py::",
    "tests/ledger/test_ledger_durability.py::",
    "tests/ledger/test_ledger_tamper.py::test_ledger_verify_names_the_first_bad_row_of_every_",
    "tests/ledger/test_ledger_tamper.py::test_a_dropped_trigger_is_reported_even_with_every_row",
    "tests/ledger/test_ledger_tamper.py::test_a_dropped_table_is_tampering_not_damage",
    "tests/ledger/test_ledger_tamper.py::test_removing_the_newest_rows_leaves_a_chain_whose_head",
    "tests/ledger/test_ledger_files.py::test_read_commands_on_a_missing_ledger_make_no_file",
    "tests/ledger/test_ledger_files.py::test_a_missing_folder_is_refused_and_not_made",
    "tests/ledger/test_ledger_files.py::test_a_ledger_newer_than_this_cloudapc_is_refused_",
    "tests/ledger/test_ledger_files.py::test_a_directory_is_refused",
    "tests/conformance/test_conformance_stability.py::",
    "tests/conformance/test_conformance_reference.py::",
    "tests/conformance/test_conformance_pytest_plugin.py::test_parametrize_with_checks_in_a_vendor",
    "tests/conformance/test_conformance_cli.py::test_plugin_checked_by_its_path",
    "tests/conformance/test_conformance_cli.py::test_bad_use_exits_2_with_one_line",
    "tests/scaling/test_scaling_admission.py::test_admission_checks_in_scaled_units_and_",
    "tests/selector/test_selector_observer.py::test_case_study_with_the_disturbance_estimated",
    "tests/stability/test_stability_guard.py::test_the_case_study_is_admitted_with_the_",
    "tests/site/test_site_faults_cli.py::",
    "tests/site/test_site_faults.py::test_the_dwell_time_holds_a_handover_back",
    "tests/runtime/test_runtime_competition.py::test_constraint_changes_reach_every_controller_and_the_safety_",
    "tests/runtime/test_runtime_oracle.py::",
    "tests/site/test_site_opcua.py::",  # each starts an OPC UA plant server (10-20 s loaded)
    "tests/site/test_site_and_cloud.py::",  # real processes, some in real time: 10 s to 2 min
    "tests/site/test_site_outage.py::",  # real time, 75 s
    "tests/plant/test_plant_server.py::",  # each starts an OPC UA plant server
    "tests/site/test_site_restarts.py::",  # thirty cloud restarts in one run, 30 s
    # measured over 10 s in the fast lane (issue 26, `-m "not slow" --durations=12`)
    "tests/market/test_market_store.py::test_a_store_that_overlaps_the_platform_s_environment",
    "tests/conformance/test_conformance_cli.py::test_good_plugin_exits_0_and_prints_counts_and",
    "tests/link/test_link_channel.py::test_the_operator_makes_the_keys_with_the_projects_comma",
    "tests/market/test_market_identity.py::test_the_store_refuses_the_sites_names_and_non_asci",
)

#: Folders whose tests share a costly session fixture across files (the conformance kit's
#: fixture site and runs): one xdist group each. Every other test is grouped with its file, so a
#: file's session and module fixtures are made once (the sandbox tests' fixture install once per
#: worker that runs them: they look at no machine-wide state but their own platform's cgroups
#: and their own fixtures' processes, so their files can run side by side).
SHARED_GROUPS = {"tests/conformance/": "conformance",
                 # the tests of real site, cloud and plant processes: one after another, and
                 # with the case study's (whose competitions load both cores), so that their
                 # loads never overlap (a sandbox's wall-clock backstop, 1 s, is far above an
                 # honest tick, but not above a tick starved by a dozen processes on two cores;
                 # and in real time a sample is 0.1 s: seen 1 late in 500 when they overlapped)
                 "tests/site/test_site_opcua.py": "case-study",
                 "tests/site/test_site_and_cloud.py": "case-study",
                 "tests/site/test_site_outage.py": "case-study",
                 "tests/site/test_site_restarts.py": "case-study",  # a core's worth of load
                 "tests/plant/": "case-study"}


@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        nodeid = item.nodeid
        if SLOW_FIXTURES.intersection(item.fixturenames) or nodeid.startswith(SLOW_TESTS):
            item.add_marker(pytest.mark.slow)
        path = nodeid.split("::", 1)[0]
        group = next((g for prefix, g in SHARED_GROUPS.items() if path.startswith(prefix)), path)
        if SLOW_FIXTURES.intersection(item.fixturenames) & {"case_study", "setpoint_changes"}:
            group = "case-study"  # tests/runtime/ and tests/scenarios/ share them
        item.add_marker(pytest.mark.xdist_group(group))


@pytest.fixture(scope="session", autouse=True)
def default_ledger(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Commands run without ``--ledger`` write here, never into the user's own ledger."""
    path = tmp_path_factory.mktemp("ledger") / "default-ledger.db"
    before = os.environ.get("CLOUDAPC_LEDGER")
    os.environ["CLOUDAPC_LEDGER"] = str(path)
    yield path
    if before is None:
        os.environ.pop("CLOUDAPC_LEDGER", None)
    else:
        os.environ["CLOUDAPC_LEDGER"] = before


@pytest.fixture(scope="session")
def case_study() -> Competition:
    """The seed's case study: the platform and every controller alone."""
    return compete(load_scenario())


@pytest.fixture(scope="session")
def setpoint_changes() -> Competition:
    return compete(load_scenario(DATA / "setpoint_changes.toml"))


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return DATA
