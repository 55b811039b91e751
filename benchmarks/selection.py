"""The figures of docs/selection.md: who wins when nobody is clean, and the first horizon.

1. ``tests/data/density_bound.toml`` with the three reference vendors: every controller's score
   per horizon, its excursion past the output bounds and whether it was eligible, and the
   whole-run index of the platform and of each controller alone.
2. The first horizon: for each scenario, a ledger with one run of it, copied, then the same
   scenario run on each copy with ``[selector] first`` at its default, ``"rating"`` and
   ``"predict"``;
   the platform's whole-run index, against the best controller alone.

    python benchmarks/selection.py [--first-only]

Every figure is a simulated run's, the same on any machine (sandboxed vendors, CPU-time budgets).
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from importlib import resources
from pathlib import Path

from cloudapc.ledger import Ledger
from cloudapc.runtime import compete
from cloudapc.scenarios import load_scenario, parse_scenario

DATA = Path(__file__).resolve().parents[1] / "tests" / "data"
VENDORS = ["inverse", "lmpc", "nmpc"]


def nobody_clean() -> None:
    c = compete(load_scenario(DATA / "density_bound.toml"), VENDORS, alone=True)
    p = c.platform
    print(f"density-bound: platform {p.sse_total:.5f}, selected {p.selected}, "
          f"{p.count('output-bound')} real samples past a bound")
    for name, r in c.alone.items():
        print(f"  {name} alone {r.sse_total:.5f}")
    for h in p.horizons:
        cells = ", ".join(f"{n} {s.total:.4g} (excursion {s.excursion:.4g}"
                          f"{'' if s.eligible else ', not eligible'})"
                          for n, s in h.scores.items())
        print(f"  horizon {h.index}: {h.active} held it, {h.winner} won: {cells}")


def first_horizon(work: Path) -> None:
    case_study = resources.files("cloudapc.scenarios").joinpath("case_study.toml").read_text()
    for text in (case_study, (DATA / "setpoint_changes.toml").read_text(),
                 (DATA / "density_bound.toml").read_text(), (DATA / "feed_gain.toml").read_text()):
        plain = parse_scenario(text)
        rated = parse_scenario(text + '\n[selector]\nfirst = "rating"\n')
        predicted = parse_scenario(text + '\n[selector]\nfirst = "predict"\n')
        base = work / f"{plain.name}.db"
        with Ledger(base) as led:
            compete(plain, VENDORS, alone=False, ledger=led)
        runs = {}
        for label, scenario in (("local-pi", plain), ("rating", rated),
                                ("predict", predicted)):
            copy = work / f"{plain.name}-{label}.db"
            shutil.copy(base, copy)
            with Ledger(copy) as led:
                runs[label] = compete(scenario, VENDORS, alone=label == "local-pi", ledger=led)
        a = runs["local-pi"]
        best_name, best = min(a.alone.items(), key=lambda kv: kv[1].sse_total)
        others = ", ".join(
            f"first = {label} {runs[label].platform.sse_total:.5f} "
            f"({runs[label].platform.selected[0]} first; "
            f"{100 * (runs[label].platform.sse_total / a.platform.sse_total - 1):+.1f} %)"
            for label in ("rating", "predict"))
        print(f"{plain.name}: first = local PI {a.platform.sse_total:.5f}, {others}, best alone "
              f"{best.sse_total:.5f} ({best_name})")


if __name__ == "__main__":
    if "--first-only" not in sys.argv:
        nobody_clean()
    with tempfile.TemporaryDirectory() as tmp:
        first_horizon(Path(tmp))
