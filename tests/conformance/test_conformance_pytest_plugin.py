"""The kit inside a vendor's own test suite: ``parametrize_with_checks`` (the ``pytest11``
plugin that comes with cloudapc), run as a vendor runs it, ``python -m pytest`` in a folder of
its own. (Not with ``pytester``: pytest refuses ``pytest_plugins`` outside the root conftest, and
a subprocess is what a vendor runs anyway.)

Readable ids (``name:check``), a failing check fails, a skip is a skip with its reason, an
expected failure that fails is xfailed, one that passes is an XPASS(strict) failure, an advisory
check that fails fails too, and a typo in an expected failure's check name is an error.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

from conformance_support import UNSIGNED, Site

VENDOR_TESTS = '''
from cloudapc.conformance.pytest_plugin import parametrize_with_checks


@parametrize_with_checks("kitfix-noisy", checks=["init", "deterministic", "signature",
                                                 "bumpless"],
                         expected_fail={"bumpless": "we think we kick"})
def test_noisy(conformance_check):
    conformance_check()


@parametrize_with_checks("kitfix-kick", checks=["bumpless"],
                         expected_fail={"bumpless": "kicks at handover, fixing in 0.0.2"})
def test_kick(conformance_check):
    conformance_check()


@parametrize_with_checks("kitfix-proportional", checks=["offset_free"])
def test_advisory(conformance_check):
    conformance_check()
'''

TYPO_TESTS = '''
from cloudapc.conformance.pytest_plugin import parametrize_with_checks


@parametrize_with_checks("kitfix-good", expected_fail={"latncy": "slow"})
def test_typo(conformance_check):
    conformance_check()
'''


def test_parametrize_with_checks_in_a_vendor_suite(fixtures_on_path: Site,
                                                   tmp_path: Path) -> None:
    site = fixtures_on_path
    suite = tmp_path / "vendor"
    suite.mkdir()
    (suite / "pytest.ini").write_text("[pytest]\n")  # the vendor's rootdir, not ours
    (suite / "test_vendor_kit.py").write_text(textwrap.dedent(VENDOR_TESTS))
    (suite / "test_vendor_typo.py").write_text(textwrap.dedent(TYPO_TESTS))
    junit = tmp_path / "junit.xml"
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-rA", "-v",
         "--continue-on-collection-errors", f"--junitxml={junit}"],
        cwd=suite, env=site.env, capture_output=True, text=True, timeout=300,
        stdin=subprocess.DEVNULL)
    out = done.stdout + done.stderr
    assert done.returncode == 1, out

    cases = {}
    for case in ET.parse(junit).getroot().iter("testcase"):
        outcome = [child for child in case if child.tag in ("failure", "skipped", "error")]
        cases[case.get("name")] = (outcome[0].tag, outcome[0].get("message") or "") \
            if outcome else ("passed", "")
    assert set(cases) == {
        "test_noisy[kitfix-noisy:init]", "test_noisy[kitfix-noisy:deterministic]",
        "test_noisy[kitfix-noisy:signature]", "test_noisy[kitfix-noisy:bumpless]",
        "test_kick[kitfix-kick:bumpless]", "test_advisory[kitfix-proportional:offset_free]",
        "test_vendor_typo",  # the collection error
    }, out
    assert cases["test_noisy[kitfix-noisy:init]"] == ("passed", ""), out

    kind, message = cases["test_noisy[kitfix-noisy:deterministic]"]
    assert kind == "failure", out
    assert "deterministic (hard) failed: two fresh instances" in message, message
    assert "seed any randomness" in message, message

    kind, message = cases["test_noisy[kitfix-noisy:signature]"]
    assert kind == "skipped", out
    assert f"signature: {UNSIGNED}" in message, message

    kind, message = cases["test_noisy[kitfix-noisy:bumpless]"]  # expected to fail, passed
    assert kind == "failure", out
    assert "[XPASS(strict)] we think we kick" in message, message

    kind, message = cases["test_kick[kitfix-kick:bumpless]"]  # expected to fail, failed
    assert kind == "skipped", out
    assert "kicks at handover, fixing in 0.0.2" in message, message

    kind, message = cases["test_advisory[kitfix-proportional:offset_free]"]
    assert kind == "failure", out
    assert "offset_free (advisory) failed: offset" in message, message

    kind, message = cases["test_vendor_typo"]
    assert kind == "error", out
    assert "no check named 'latncy'" in out, out

    # the terminal report a vendor reads: ids and the reason of the skip
    for test_id in ("test_vendor_kit.py::test_noisy[kitfix-noisy:init] PASSED",
                    "test_vendor_kit.py::test_noisy[kitfix-noisy:deterministic] FAILED",
                    "test_vendor_kit.py::test_noisy[kitfix-noisy:signature] SKIPPED",
                    "test_vendor_kit.py::test_noisy[kitfix-noisy:bumpless] FAILED",
                    "test_vendor_kit.py::test_kick[kitfix-kick:bumpless] XFAIL"):
        assert test_id in out, out
    assert f"signature: {UNSIGNED}" in out
    assert "3 failed, 1 passed, 1 skipped, 1 xfailed, 1 error" in out, out
