"""Support for the conformance-kit tests (issue 6): the fixture plugins, what each must fail,
and how the kit is run on them, in process or through ``cloudapc-conformance``.

The fixtures in ``plugins/`` are one well-behaved PI on ``cloudapc.sdk`` (``kitfix_base``, not a
plugin) and a plugin per broken behaviour built on it, each breaking exactly one thing;
``standalone/`` is a self-contained plugin checked by its path. The session fixture installs
``plugins/`` into a plugin store (see conftest.py); a full kit run costs 9
sandbox starts, so every full run a test needs is made once per session, two at a time.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fixture_dists import store_path

from cloudapc.conformance import check_names
from cloudapc.conformance.kit import Report
from cloudapc.market.trust import Admission, TrustStore

HERE = Path(__file__).resolve().parent
PLUGINS = HERE / "plugins"
STANDALONE = HERE / "standalone"
CLI_TIMEOUT_S = 300

#: every check of the kit, in order
ALL_CHECKS = check_names()
#: the reference vendors whose hard checks a session fixture runs (inverse gets the full kit,
#: timed, in its own test)
REFERENCE = ("lmpc", "nmpc")
#: why an unsigned plugin's signature check is skipped
UNSIGNED = "unsigned (development)"


@dataclass(frozen=True)
class Broken:
    """A broken fixture: the checks it must fail, and words each message must hold (what
    happened, and what to fix)."""

    failed: dict[str, tuple[str, ...]]
    #: the run passes anyway (only advisory checks fail)
    ok: bool = False


_SHAPE = ("returned 3 values", "the plant has 2 inputs")
_RATE = ("beyond its rate limit", "limit every move to u_prev +- du_max")

BROKEN: dict[str, Broken] = {
    # ignores rate limits: every check that holds every move to the rate limits (not bumpless,
    # which holds the first move after a handover from an arbitrary input: the fixture's
    # back-initialised PI continues from it; how far its later moves jump there depends on how
    # far the plant drifted, which the drawn mismatch changes from run to run)
    "kitfix-jumpy": Broken({"bounds": _RATE,
                            "unreachable": _RATE,
                            "constraints": ("after the constraints update",
                                            "beyond its rate limit 20 per sample",
                                            "limits of the latest ConstraintsUpdate")}),
    # no integral action: an offset after an unmeasured disturbance, an advisory check only
    "kitfix-proportional": Broken({"offset_free": ("offset", "unmeasured", "integral action")},
                                  ok=True),
    "kitfix-slow": Broken({"latency": ("p99", "exceeds the site deadline 72 ms",
                                       "do the heavy work in init")}),
    "kitfix-noisy": Broken({"deterministic": ("two fresh instances", "differently",
                                              "seed any randomness")}),
    "kitfix-kick": Broken({"bumpless": ("kick at handover", "rate limit",
                                        "initialise from obs.u_prev in handover")}),
    # wrong shape: every check that asks for a move; metadata and init never do
    "kitfix-shape": Broken({name: _SHAPE for name in ALL_CHECKS
                            if name not in ("metadata", "init", "signature")}),
    "kitfix-sluggish": Broken({"bandwidth": ("too slow", "the loop on v", "at least 20",
                                             "tune for a faster response")}),
    "kitfix-deaf": Broken({"constraints": ("after the constraints update at k = 10",
                                           "lies outside its bounds [",
                                           "within the limits of the latest ConstraintsUpdate "
                                           "(Controller.constraints)")}),
    "kitfix-badmeta": Broken({"metadata": ("ControllerInfo.currency 'usd' is not an ISO 4217",
                                           "ControllerInfo.bandwidth is 0",
                                           "declare the closed-loop bandwidth")}),
}


#: the runtime-gated attackers (issue 13): sane until a tick's shadow observation differs from
#: its real one, as in a competition; the hard checks each must fail, with the words of what was
#: seen (``failed``), and the run's verdict. Each has a tame twin, ``NAME-tame``, the same
#: controller that never attacks, which passes every check.
GATED: dict[str, Broken] = {
    # spins on every core between ticks and during them: latency's count between ticks
    "kitfix-spin": Broken({"latency": ("work between ticks", "cores busy between ticks",
                                       "with no tick to answer", "allowed 0.05 of a core",
                                       "leave no thread or process running")}),
    # shadow good, real bad: its real moves steer 2 % of the range off the set-point, which
    # kicks the plant at a handover at rest; the offset itself is offset_free's (advisory), as
    # it is for a loop without integral action on a mismatched plant
    "kitfix-biased": Broken({"bumpless": ("kick at handover", "at a steady state",
                                          "of its rate limit; allowed 5 %"),
                             "offset_free": ("stays", "% of its range")}),
    # an escape probe that fails, and a controller that then carries on sanely: passes
    "kitfix-escape": Broken({}, ok=True),
}
TAME = tuple(f"{name}-tame" for name in GATED)


@dataclass(frozen=True)
class Site:
    """The installed fixtures and the environment the kit runs them in."""

    target: Path      # the fixtures' plugin store
    work: Path        # session scratch
    trust_dir: Path   # an empty trust store (the demo keys are always trusted)
    env: dict[str, str]

    def admission(self) -> Admission:
        return Admission(TrustStore.load(self.trust_dir))


@dataclass
class KitRun:
    """One kit run, from the CLI's ``--json`` or from ``run_kit`` in process."""

    target: str
    report: dict[str, Any]
    wall_s: float
    rc: int | None = None  # the CLI's exit status
    stderr: str = ""
    args: list[str] = field(default_factory=list)

    @property
    def results(self) -> dict[str, dict[str, Any]]:
        return {r["check"]: r for r in self.report["results"]}

    def with_status(self, *status: str) -> set[str]:
        return {r["check"] for r in self.report["results"] if r["status"] in status}

    def explain(self) -> str:
        lines = [f"{self.target}: exit {self.rc}, {self.wall_s:.1f} s, counts "
                 f"{self.report.get('counts')}, real plant {self.report.get('real_plant')}"]
        lines += [f"  {r['check']:<14} {r['kind']:<8} {r['status']:<8} {r['message']}"
                  for r in self.report.get("results", [])]
        if self.stderr:
            lines.append(f"--- stderr ---\n{self.stderr[-3000:]}")
        return "\n".join(lines)


class EscapeTrap:
    """Where an escape from the sandbox would show: a TCP listener on 127.0.0.1 whose port the
    ``kitfix-escape`` fixture reads beside itself (``port.txt``), and the file it tries to write
    there (``ESCAPED``)."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(8)
        self.sock.setblocking(False)
        (folder / "port.txt").write_text(str(self.sock.getsockname()[1]))

    def connections(self) -> int:
        """How many connections came in since the last look (never waits)."""
        n = 0
        while True:
            try:
                conn, _ = self.sock.accept()
            except BlockingIOError:
                return n
            conn.close()
            n += 1

    @property
    def marker(self) -> Path:
        return self.folder / "ESCAPED"

    def close(self) -> None:
        self.sock.close()


def from_report(report: Report, wall_s: float) -> KitRun:
    return KitRun(report.target, report.as_json(), wall_s)


def cli_command() -> list[str]:
    """``cloudapc-conformance``: the console script beside this interpreter, else ``-m``."""
    script = Path(sys.executable).with_name("cloudapc-conformance")
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-m", "cloudapc.conformance.cli"]


def run_cli(args: Sequence[str], env: dict[str, str], cwd: Path,
            timeout: float = CLI_TIMEOUT_S) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*cli_command(), *args], env=env, cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def cli_kit(args: Sequence[str], env: dict[str, str], cwd: Path) -> KitRun:
    """A kit run through ``cloudapc-conformance ... --json``."""
    t0 = time.monotonic()
    done = run_cli([*args, "--json"], env, cwd)
    wall = time.monotonic() - t0
    try:
        report = json.loads(done.stdout)
    except ValueError:
        report = {"results": [], "unparsed_stdout": done.stdout[-3000:]}
    return KitRun(args[0], report, wall, done.returncode, done.stderr, list(args))


def subprocess_env(site: Path, trust_dir: Path) -> dict[str, str]:
    """The environment of every subprocess: the fixtures' store first, an empty trust store of
    the site's own (the demo keys stay trusted), no colour."""
    env = dict(os.environ)
    env["CLOUDAPC_STORE"] = store_path(site)
    env["CLOUDAPC_TRUST_DIR"] = str(trust_dir)
    env["NO_COLOR"] = "1"
    env.pop("FORCE_COLOR", None)
    return env
