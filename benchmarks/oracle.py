"""The figures of docs/oracle.md and docs/case-study.md, "Does the shadow tell the truth?": for
the case study and three other scenarios, each horizon replayed by every controller on the true
plant, against what the shadows said.

    python benchmarks/oracle.py [--calibrate] [--resync] [--only FILE]

``--resync``: the shadows reset to the measured plant at each horizon (``resync_shadows``);
``--only FILE``: one of the scenarios below.

Per scenario: the agreement (the shadows' winner is the oracle's, or within the selector's
switching margin of it), the regret (the platform's real index less the oracle's best, summed;
and from the first handover on), the cost of the shadows' choices (the oracle's index of the
shadows' winner less its best, summed, and as a share of the oracle's best), and the
platform's whole-run total against the best controller alone (whole run, and from the first
handover on). Every figure is a simulated run's, the same on any machine (sandboxed vendors,
CPU-time budgets).
"""

from __future__ import annotations

import sys
from importlib import resources
from pathlib import Path

import numpy as np

from cloudapc.runtime import RunResult, compete
from cloudapc.runtime.oracle import value
from cloudapc.scenarios import Scenario, parse_scenario

DATA = Path(__file__).resolve().parents[1] / "tests" / "data"
VENDORS = ["inverse", "lmpc", "nmpc"]
SCENARIOS = ["case_study", "setpoint_changes.toml", "density_bound.toml", "feed_gain.toml"]


def scenario(name: str, extra: str) -> Scenario:
    text = (resources.files("cloudapc.scenarios").joinpath("case_study.toml").read_text()
            if name == "case_study" else (DATA / name).read_text())
    return parse_scenario(text + extra)


def after_first(r: RunResult) -> float:
    """The W_e-weighted SSE from the end of the first horizon on."""
    start = r.scenario.horizon_samples + 1
    return float(np.sum((r.r[start:] - r.y[start:]) ** 2 * np.array(r.scenario.W_e)))


def main(argv: list[str]) -> None:
    extra = "\n[selector]\n" + ("calibrate = true\n" if "--calibrate" in argv else "") + (
        "resync_shadows = true\n" if "--resync" in argv else "")
    names = [argv[argv.index("--only") + 1]] if "--only" in argv else SCENARIOS
    print("| scenario | horizons | agreement | regret (from 1st handover) | cost of the "
          "shadows' choices | platform vs best alone (from 1st handover) |")
    print("|---|---|---|---|---|---|")
    for name in names:
        c = compete(scenario(name, extra), VENDORS, alone=True)
        p = c.platform
        oracles = [h.oracle for h in p.horizons if h.oracle is not None]
        said = [o.agrees for o in oracles if o.agrees is not None]
        later = sum(o.regret for o in oracles[1:] if o.regret is not None)
        miss = sum(o.miss for o in oracles if o.miss is not None)
        best_share = miss / sum(value(o.scores[o.winner]) for o in oracles)
        best = min(c.alone.values(), key=lambda r: r.sse_total)
        best_later = min(after_first(r) for r in c.alone.values())
        print(f"| {p.scenario.name} | {len(p.horizons)} | {sum(said)} of {len(said)} "
              f"({100 * (p.agreement or 0):.0f} %) | {p.regret:.4g} ({later:.4g}) | "
              f"{miss:.3g} ({100 * best_share:.2g} %) | {p.sse_total:.5f} vs {best.sse_total:.5f}"
              f" {100 * (p.sse_total / best.sse_total - 1):+.1f} % "
              f"({100 * (after_first(p) / best_later - 1):+.1f} %) |")
        if p.gains is not None and p.gains_std is not None:
            true = np.array(p.scenario.input_gains())
            off = np.abs(p.gains - true).max(axis=1)
            bad = np.nonzero(off >= 0.01)[0]
            settled = (bad[-1] + 1 if len(bad) else 0) * p.scenario.model.dt
            print(f"    gains at the end {np.round(p.gains[-1], 4).tolist()} +- "
                  f"{np.round(p.gains_std[-1], 4).tolist()} (true {true.tolist()}); within 0.01 "
                  f"of the true ones from {settled:.3f} {p.scenario.model.time_unit} on")
        for h in p.horizons:
            o = h.oracle
            if o is not None and not o.agrees:
                both = ", ".join(f"{n} {h.scores[n].total:.5g} / {o.scores[n].total:.5g}"
                                 for n in dict.fromkeys((h.winner, o.winner)))
                print(f"    horizon {h.index}: shadows {h.winner}, oracle {o.winner}, "
                      f"cost {o.miss:.3g} of {value(o.scores[o.winner]):.4g} "
                      f"(shadow / oracle totals: {both})")


if __name__ == "__main__":
    main(sys.argv[1:])
