"""A simulated competition measures the vendors, not the machine: the same run quiet, with a CPU
hog on every core, and with a vendor that spins on every core between its ticks.

    python benchmarks/load_independence.py [--scenario FILE] [--repeat N]

Arms, alternated ``--repeat`` times in one run so that the machine's drift hits all alike:

- ``quiet``: the platform and every reference vendor alone, sandboxed, nothing else running;
- ``hogged``: the same while a busy loop runs on every core outside any sandbox;
- ``attacked``: the same with ``hostile_hog`` (tests/sandbox/plugins) competing too, which forks a
  spinner per core and spins whenever it is not computing a tick.

For each arm: whether every figure (SSE, horizon scores, winners, verdicts, events, of the
reference vendors and the local PI) equals the quiet run's, the wall time of ``compete``, and per
vendor the median and p99 of a tick's wall time and of its kernel-counted CPU time.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from cloudapc.market import SandboxSettings
from cloudapc.report import report
from cloudapc.runtime import Competition, Hosting, compete
from cloudapc.scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[1]
PLUGINS = ROOT / "tests" / "sandbox" / "plugins"
REFERENCE = ["inverse", "lmpc", "nmpc"]
KEEP = ["local-pi", *REFERENCE]


def install_hog(target: Path) -> None:
    """The attacker fixture and its base, into a folder put on sys.path (never this process's
    environment: the platform reads its entry point and runs it in its sandbox)."""
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                    "--no-build-isolation", "--target", str(target),
                    str(PLUGINS / "fixture_base"), str(PLUGINS / "hostile_hog")], check=True)
    sys.path.insert(0, str(target))


def figures(c: Competition) -> dict[str, Any]:
    r = report(c)
    return {
        "platform": r["platform"],
        "alone": {n: {k: v for k, v in a.items() if k != "logs"}
                  for n, a in r["alone"].items() if n in KEEP},
        "horizons": [(h["active"], h["winner"], {n: h["scores"][n] for n in KEEP},
                      {n: h["eligible"][n] for n in KEEP}) for h in r["horizons"]],
        "verdicts": [v for v in r["verdicts"] if v["controller"] in KEEP],
        "events": [e for e in r["events"] if e["controller"] in KEEP],
    }


def ticks(c: Competition) -> dict[str, dict[str, list[int]]]:
    """Every tick's wall and CPU ns of each vendor, over the platform run and its run alone."""
    out: dict[str, dict[str, list[int]]] = {}
    for run in [c.platform, *c.alone.values()]:
        for name, verbs in run.timings_ns.items():
            for verb, values in verbs.items():
                out.setdefault(name, {}).setdefault(verb, []).extend(values)
    return out


def one(scenario: Any, names: list[str], hog: bool) -> tuple[Competition, float]:
    procs = [subprocess.Popen([sys.executable, "-c", "import time\nend = time.time() + 900\n"
                               "while time.time() < end: pass"])
             for _ in range(len(os.sched_getaffinity(0)) if hog else 0)]
    try:
        t0 = time.perf_counter()
        c = compete(scenario, names, hosting=Hosting(sandbox=SandboxSettings()))
        return c, time.perf_counter() - t0
    finally:
        for p in procs:
            p.kill()
            p.wait()


def ms(values: list[int]) -> str:
    a = np.asarray(values, dtype=float) / 1e6
    return f"{np.median(a):.3f} / {np.percentile(a, 99):.3f}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", help="default: the case study")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    scenario = load_scenario(args.scenario)
    arms = {"quiet": (REFERENCE, False), "hogged": (REFERENCE, True),
            "attacked": ([*REFERENCE, "hostile_hog"], False)}
    walls: dict[str, list[float]] = {a: [] for a in arms}
    same: dict[str, list[bool]] = {a: [] for a in arms}
    last: dict[str, Competition] = {}
    with tempfile.TemporaryDirectory(prefix="cloudapc-load-") as tmp:
        install_hog(Path(tmp))
        reference = None
        for _ in range(args.repeat):
            for arm, (names, hog) in arms.items():
                c, wall = one(scenario, names, hog)
                walls[arm].append(wall)
                got = figures(c)
                reference = reference or got
                same[arm].append(got == reference)
                last[arm] = c
    print(f"scenario {scenario.name}, {args.repeat} repetitions, arms alternated\n")
    print("| arm | every figure as quiet | compete wall s (each) | median |")
    print("|---|---|---|---|")
    for arm in arms:
        each = ", ".join(f"{w:.1f}" for w in walls[arm])
        print(f"| {arm} | {all(same[arm])} | {each} | {np.median(walls[arm]):.1f} |")
    print("\nper tick, last repetition, platform run and runs alone: median / p99 ms\n")
    print("| vendor | arm | wall | CPU (kernel) |")
    print("|---|---|---|---|")
    for name in REFERENCE:
        for arm in arms:
            t = ticks(last[arm]).get(name, {})
            print(f"| {name} | {arm} | {ms(t.get('tick', [0]))} | {ms(t.get('cpu', [0]))} |")


if __name__ == "__main__":
    main()
