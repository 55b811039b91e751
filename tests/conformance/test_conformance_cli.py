"""``cloudapc-conformance`` as a subprocess, as a vendor or a site runs it: exit 0 only if every
hard check passed, 1 otherwise, 2 for bad use in one line on stderr; the summary always counts
what ran, passed, failed and was skipped, and says why each skip; expected failures are strict.

The full runs of the broken fixtures (test_conformance_broken.py) check the exit status and the
JSON of whole runs; these use ``--checks`` to stay short.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from conformance_support import PLUGINS, STANDALONE, UNSIGNED, Site, run_cli

from cloudapc.conformance.plant import Mismatch
from cloudapc.model import get_plant

PREFIX = "cloudapc-conformance: error: "


def cli(site: Site, tmp_path: Path, *args: str, cwd: Path | None = None
        ) -> tuple[int, str, str]:
    env = {**site.env, "TMPDIR": str(_tmp(tmp_path))}  # resolve(PATH) installs in a temp dir
    done = run_cli(list(args), env, cwd or tmp_path)
    return done.returncode, done.stdout, done.stderr


def cli_json(site: Site, tmp_path: Path, *args: str, cwd: Path | None = None
             ) -> tuple[int, dict[str, Any], str]:
    rc, out, err = cli(site, tmp_path, *args, "--json", cwd=cwd)
    try:
        return rc, json.loads(out), err
    except ValueError:
        pytest.fail(f"exit {rc}, not JSON on stdout:\n{out[-2000:]}\n--- stderr ---\n{err}")


def _tmp(tmp_path: Path) -> Path:
    d = tmp_path / "tmp"
    d.mkdir(exist_ok=True)
    return d


def _summary(out: str) -> str:
    """The summary line (rich may wrap the table, never the summary's first line)."""
    lines = [ln for ln in out.splitlines() if " on surge-tank: " in ln]
    assert len(lines) == 1, out
    return lines[0]


def test_good_plugin_exits_0_and_prints_counts_and_skip_reasons(kit_site: Site,
                                                                tmp_path: Path) -> None:
    rc, out, err = cli(kit_site, tmp_path, "kitfix-good", "--checks", "metadata,init,signature")
    assert rc == 0, out + err
    assert _summary(out) == (
        "kitfix-good on surge-tank: PASSED: 3 checks, 2 ran, 2 passed, 0 failed, 1 skipped, "
        "0 failed as expected, 0 passed unexpectedly, 0 errors"), out
    assert f"  skipped signature: {UNSIGNED}" in out, out
    assert "conformance of kitfix-good on surge-tank" in out  # the table
    for check in ("metadata", "init", "signature"):  # progress, one line per check
        assert any(ln.split()[:1] == [check] for ln in err.splitlines()), err


def test_broken_plugin_exits_1_and_still_prints_counts_and_skip_reasons(
        kit_site: Site, tmp_path: Path) -> None:
    rc, out, err = cli(kit_site, tmp_path, "kitfix-badmeta", "--checks", "metadata,signature")
    assert rc == 1, out + err
    assert _summary(out) == (
        "kitfix-badmeta on surge-tank: FAILED: 2 checks, 1 ran, 0 passed, 1 failed, 1 skipped, "
        "0 failed as expected, 0 passed unexpectedly, 0 errors"), out
    assert f"  skipped signature: {UNSIGNED}" in out, out


def test_a_run_in_which_nothing_ran_does_not_pass(kit_site: Site, tmp_path: Path) -> None:
    """Checks that all skip must not add up to a pass (the issue's "checks that silently
    shrink to nothing")."""
    rc, report, err = cli_json(kit_site, tmp_path, "kitfix-good", "--checks", "signature")
    assert rc == 1, (report, err)
    assert report["ok"] is False
    assert report["counts"]["ran"] == 0 and report["counts"]["skipped"] == 1


def _empty_dir(tmp: Path) -> str:
    (tmp / "empty").mkdir()
    return str(tmp / "empty")


def _no_entry_point(tmp: Path) -> str:
    dest = tmp / "kitfix_base"  # a valid distribution, but not a plugin
    shutil.copytree(PLUGINS / "kitfix_base", dest,
                    ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    return str(dest)


def _text_file(tmp: Path) -> str:
    (tmp / "notes.txt").write_text("not a plugin\n")
    return str(tmp / "notes.txt")


#: arguments (a function of a scratch folder), words the one line of stderr must hold
BAD_USE: list[Any] = [
    pytest.param(lambda t: ["kitfix-nosuch"],
                 ["no controller plugin named 'kitfix-nosuch' is installed", "kitfix-good",
                  "cloudapc-market install"], id="unknown-name"),
    pytest.param(lambda t: ["kitfix-good", "--expected-fail", "latency"],
                 ["--expected-fail 'latency'", "write CHECK=REASON"], id="expected-fail-no-="),
    pytest.param(lambda t: ["kitfix-good", "--expected-fail", "latency="],
                 ["write CHECK=REASON"], id="expected-fail-no-reason"),
    pytest.param(lambda t: ["kitfix-good", "--expected-fail", "=slow"],
                 ["write CHECK=REASON"], id="expected-fail-no-check"),
    pytest.param(lambda t: ["kitfix-good", "--expected-fail", "latncy=slow"],
                 ["no check named 'latncy'", "the checks are metadata, init"],
                 id="expected-fail-unknown-check"),
    pytest.param(lambda t: ["kitfix-good", "--checks", "init,bumples"],
                 ["no check named 'bumples'"], id="checks-unknown-check"),
    pytest.param(lambda t: ["kitfix-good", "--checks", "init", "--expected-fail",
                            "latency=slow"],
                 ["--expected-fail names latency", "could never be confirmed"],
                 id="expected-fail-not-checked"),
    pytest.param(lambda t: ["kitfix-good", "--checks", ","], ["--checks names no check"],
                 id="checks-empty"),
    pytest.param(lambda t: ["kitfix-good", "--plant", "boiler"],
                 ["unknown plant 'boiler'", "surge-tank"], id="unknown-plant"),
    pytest.param(lambda t: ["kitfix-good", "--seed", "-1"],
                 ["--seed -1", "a seed is a non-negative integer"], id="seed-negative"),
    pytest.param(lambda t: [str(t / "missing")], ["does not exist"], id="path-missing"),
    pytest.param(lambda t: [_empty_dir(t)], ["has no pyproject.toml", "not a plugin"],
                 id="path-not-a-source-tree"),
    pytest.param(lambda t: [_no_entry_point(t)],
                 ["declares no entry point in 'cloudapc.controllers'"],
                 id="path-without-entry-point"),
    pytest.param(lambda t: [_text_file(t)], ["could not be installed"], id="path-a-text-file"),
]


@pytest.mark.parametrize(("make_args", "words"), BAD_USE)
def test_bad_use_exits_2_with_one_line(kit_site: Site, tmp_path: Path,
                                       make_args: Callable[[Path], list[str]],
                                       words: list[str]) -> None:
    rc, out, err = cli(kit_site, tmp_path, *make_args(tmp_path))
    assert rc == 2, out + err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(PREFIX), err
    for word in words:
        assert word in lines[0], lines[0]
    assert out == ""


def test_expected_failure_is_xfailed_and_exits_0(kit_site: Site, tmp_path: Path) -> None:
    reason = "unseeded noise, fixed in 0.0.2"
    rc, report, err = cli_json(kit_site, tmp_path, "kitfix-noisy", "--checks",
                               "deterministic,signature", "--expected-fail",
                               f"deterministic={reason}")
    assert rc == 0, (report, err)
    assert report["ok"] is True
    det = report["results"][0]
    assert det["check"] == "deterministic" and det["status"] == "xfailed", det
    assert det["message"].startswith(f"failed as expected ({reason}): two fresh instances")
    counts = report["counts"]
    assert (counts["ran"], counts["xfailed"], counts["failed"], counts["skipped"]) == \
        (1, 1, 0, 1), counts


def test_expected_failure_that_passes_is_xpassed_and_exits_1(kit_site: Site,
                                                             tmp_path: Path) -> None:
    rc, out, err = cli(kit_site, tmp_path, "kitfix-good", "--checks", "init,metadata",
                       "--expected-fail", "init=a bad spec crashed us once")
    assert rc == 1, out + err
    assert _summary(out) == (
        "kitfix-good on surge-tank: FAILED: 2 checks, 2 ran, 1 passed, 0 failed, 0 skipped, "
        "0 failed as expected, 1 passed unexpectedly, 0 errors"), out
    rc, report, err = cli_json(kit_site, tmp_path, "kitfix-good", "--checks", "init",
                               "--expected-fail", "init=a bad spec crashed us once")
    assert rc == 1 and report["ok"] is False
    (init,) = report["results"]
    assert init["status"] == "xpassed", init
    assert init["message"].startswith("expected to fail (a bad spec crashed us once) but passed: "
                                      "remove --expected-fail init"), init


def test_plugin_checked_by_its_path(kit_site: Site, tmp_path: Path) -> None:
    """``cloudapc-conformance .`` in a vendor's source tree: installed and checked."""
    src = tmp_path / "standalone"
    shutil.copytree(STANDALONE, src, ignore=shutil.ignore_patterns("build", "*.egg-info",
                                                                  "__pycache__"))
    rc, report, err = cli_json(kit_site, tmp_path, ".", "--checks", "metadata,init,signature",
                               cwd=src)
    assert rc == 0, (report, err)
    assert report["target"] == "kitfix-standalone"
    assert [r["status"] for r in report["results"]] == ["passed", "passed", "skipped"], report
    assert report["results"][2]["message"].startswith(UNSIGNED)


def test_an_expected_failure_that_is_skipped_cannot_be_confirmed_and_fails(
        kit_site: Site, tmp_path: Path) -> None:
    rc, out, err = cli(kit_site, tmp_path, "kitfix-good", "--checks", "signature",
                       "--expected-fail", "signature=not signed yet", "--json")
    assert rc == 1, out + err
    (result,) = json.loads(out)["results"]
    assert result["status"] == "xpassed" and "cannot be confirmed" in result["message"]


def test_the_real_plant_s_seed_is_reported_and_runs_it_again(kit_site: Site,
                                                              tmp_path: Path) -> None:
    """A failure can be reproduced: the seed of the run's plant mismatch is in the JSON and in
    the summary, and ``--seed`` draws the same plant."""
    gains = Mismatch.draw(get_plant("surge-tank"), 7).gains
    rc, report, err = cli_json(kit_site, tmp_path, "kitfix-good", "--checks", "init",
                               "--seed", "7")
    assert rc == 0, (report, err)
    assert report["seed"] == 7
    assert report["real_plant"] == {"seed": 7, "input_gains": {"q_i": gains[0],
                                                               "q_w": gains[1]}}
    rc, out, err = cli(kit_site, tmp_path, "kitfix-good", "--checks", "init", "--seed", "7")
    assert rc == 0, out + err
    line = f"real plant: seed 7: input gains q_i {100 * (gains[0] - 1):+.1f} %, q_w " \
           f"{100 * (gains[1] - 1):+.1f} % (the same again: --seed 7)"
    assert line in out.splitlines(), out
    rc, report, err = cli_json(kit_site, tmp_path, "kitfix-good", "--checks", "init")
    assert isinstance(report["seed"], int) and report["seed"] >= 0, "a fresh seed, reported"
