"""Today's code against an older commit, benchmarked interleaved in one run on this machine.

    python benchmarks/compare.py --against 3e74a9f [--rounds 3] [--no-compete]

Every speed-up is then a ratio of two figures that shared the machine's load: the rounds
alternate the two trees, task by task. Each tree gets an environment of its own (a hard-linked
copy of this checkout's ``.venv`` whose ``cloudapc`` is that tree's: nothing is downloaded), a
plugin store with its own reference vendors built and installed from its ``vendor_plugins``
(built and signed as that commit does it), and a ledger of its own, warmed by one untimed
``compete`` so that admission (the conformance kit, once per ledger) is outside the figures.

Per round and tree: each reference MPC alone in process (the median tick, as ``bench``
measures it), the sandbox channel's echo round trip (median), one ``rk4_step`` of the surge tank
and one prediction of the selector's disturbance observer (the best of five timeit repeats),
and, unless ``--no-compete``, the
default ``cloudapc-market compete`` (sandboxed, with its ledger), timed from outside. The last
compete's Table 2 of both trees is compared too, so a speed-up that changed a figure shows.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
VENDORS = ("inverse", "lmpc", "nmpc")

#: run inside a tree's environment: the medians of one round, as JSON on stdout
WORKER = """
import json, numpy as np
from cloudapc.bench import echo_round_trip
from cloudapc.runtime import Hosting, close_sessions, open_sessions, run, scenario_spec
from cloudapc.scenarios import load_scenario
scenario = load_scenario(); spec = scenario_spec(scenario)
out = {}
for name in ("lmpc", "nmpc"):
    sessions = open_sessions([name], spec, Hosting(in_process=True))
    try:
        r = run(scenario, sessions, initial=name, compete=False)
    finally:
        close_sessions(sessions)
    out[name + " tick ms"] = float(np.median(r.timings_ns[name]["tick"])) / 1e6
out["echo round trip us"] = float(np.median(echo_round_trip(spec))) / 1e3
import timeit
from cloudapc.model import SURGE_TANK, rk4_step
try:
    from cloudapc.observer import DisturbanceObserver
except ImportError:  # a tree from before it left the selector
    from cloudapc.selector.observer import DisturbanceObserver
def each_us(fn):
    return min(timeit.repeat(fn, number=2000, repeat=5)) / 2000 * 1e6
x, u, d = [10.0, 1.4], [600.0, 150.0], [1.8]
out["rk4_step us"] = each_us(lambda: rk4_step(SURGE_TANK, x, u, d, SURGE_TANK.dt))
observer = DisturbanceObserver(SURGE_TANK, gains=(1,))
out["disturbance observer predict us"] = each_us(lambda: observer.predict(u))
print(json.dumps(out))
"""


class Tree:
    """One commit's code with its own environment, plugin store and ledger."""

    def __init__(self, label: str, source: Path, work: Path) -> None:
        self.label, self.source = label, source
        self.venv = work / f"{label}-venv"
        self.env = dict(os.environ, CLOUDAPC_STORE=str(work / f"{label}-store"),
                        CLOUDAPC_LEDGER=str(work / f"{label}-ledger.db"), MPLBACKEND="Agg",
                        PYTHONPATH="")
        self.python = str(self.venv / "bin" / "python")

    def build(self, base_venv: Path) -> None:
        """The environment, then the tree's vendors into its store."""
        subprocess.run(["cp", "-al", str(base_venv), str(self.venv)], check=True)
        (site,) = (self.venv / "lib").glob("python*/site-packages")
        for stale in list(site.glob("__editable__*cloudapc*")):  # the checkout's import hook
            stale.unlink()  # (cloudapc's metadata stays: plugins' requirements are held to it)
        (site / "cloudapc-tree.pth").write_text(f"{self.source}\n")
        wheels = self.venv / "wheels"
        build = self.source / "vendor_plugins" / "build.py"
        if build.is_file():  # a tree that signs its vendors as it builds them (issue 25 on)
            subprocess.run([self.python, str(build), str(wheels)], check=True, env=self.env,
                           cwd=self.source, stdout=subprocess.DEVNULL)
        else:  # one whose source trees hold their signed manifests
            subprocess.run([self.python, "-m", "pip", "wheel", "-q", "--no-deps", "-w",
                            str(wheels), *(str(self.source / "vendor_plugins" / v)
                                           for v in VENDORS)],
                           check=True, env=self.env, cwd=self.source)
        subprocess.run([self.python, "-m", "cloudapc.cli", "install",
                        *map(str, sorted(wheels.glob("*.whl")))], check=True, env=self.env,
                       cwd=self.source, stdout=subprocess.DEVNULL)
        where = subprocess.run([self.python, "-c", "import cloudapc; print(cloudapc.__file__)"],
                               check=True, env=self.env, capture_output=True, text=True,
                               cwd=self.source)
        if not where.stdout.startswith(str(self.source)):
            raise SystemExit(f"{self.label}: cloudapc comes from {where.stdout.strip()}, not "
                             f"from {self.source}")

    def compete(self, report: Path | None = None) -> float:
        """The default compete, its wall time in s (from outside: the process's whole life)."""
        cmd = [self.python, "-m", "cloudapc.cli", "compete"]
        if report is not None:
            cmd += ["--json", str(report)]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, env=self.env, cwd=self.source,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return time.perf_counter() - t0

    def ticks(self) -> dict[str, float]:
        done = subprocess.run([self.python, "-c", WORKER], check=True, env=self.env,
                              cwd=self.source, capture_output=True, text=True)
        return json.loads(done.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def export(commit: str, into: Path) -> Path:
    into.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(HERE), "archive", commit], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def table2(report: Path) -> dict[str, float]:
    data = json.loads(report.read_text())
    rows = {"platform": data["platform"]}
    rows.update(data.get("alone", {}))
    return {label: float(r["sse_total"]) for label, r in rows.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", required=True, help="the older commit")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--no-compete", action="store_true")
    args = parser.parse_args()
    base_venv = HERE / ".venv"
    with tempfile.TemporaryDirectory(prefix="cloudapc-compare-") as tmp:
        work = Path(tmp)
        trees = [Tree(args.against, export(args.against, work / "old"), work),
                 Tree("today", export("HEAD", work / "new") if _clean() else HERE, work)]
        for tree in trees:
            print(f"building {tree.label} ...", file=sys.stderr)
            tree.build(base_venv)
            if not args.no_compete:
                tree.compete()  # admission, untimed
        figures: dict[str, dict[str, list[float]]] = {t.label: {} for t in trees}
        for i in range(args.rounds):
            for tree in trees if i % 2 == 0 else trees[::-1]:  # who goes first alternates
                print(f"round {i + 1}/{args.rounds}: {tree.label}", file=sys.stderr)
                row = tree.ticks()
                if not args.no_compete:
                    last = i == args.rounds - 1
                    row["compete wall s"] = tree.compete(work / f"{tree.label}.json"
                                                         if last else None)
                for key, value in row.items():
                    figures[tree.label].setdefault(key, []).append(value)
        old, new = (figures[t.label] for t in trees)
        print(f"\n{'median of ' + str(args.rounds) + ' rounds':28s} {args.against:>12s} "
              f"{'today':>12s} {'old / today':>12s}")
        for key in old:
            a, b = statistics.median(old[key]), statistics.median(new[key])
            print(f"{key:28s} {a:12.4g} {b:12.4g} {a / b:12.2f}")
        if not args.no_compete:
            sse = [table2(work / f"{t.label}.json") for t in trees]
            print("\nTable 2, SSE total (W_e):")
            for label in sse[0]:
                print(f"  {label:10s} {sse[0][label]:.6f} {sse[1].get(label, float('nan')):.6f}")


def _clean() -> bool:
    """Whether the checkout is as HEAD has it (then HEAD is exported, like the older commit)."""
    return not subprocess.run(["git", "-C", str(HERE), "status", "--porcelain"], check=True,
                              capture_output=True, text=True).stdout.strip()


if __name__ == "__main__":
    main()
