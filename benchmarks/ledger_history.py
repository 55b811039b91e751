"""The ratings' history read at a run's start, and one horizon's write, against the ledger's
size (docs/benchmarks.md).

    python benchmarks/ledger_history.py [--runs 300]

Crafted case-study-shaped runs (12 horizons, 4 controllers, an event and a payment each) are
written through the real ledger; after 1, 10, 100 and the last run the history is read once.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from cloudapc.ledger import Ledger, Payment, VendorEntry
from cloudapc.runtime import Event, HorizonRecord
from cloudapc.scenarios import load_scenario
from cloudapc.selector import Score

NAMES = ("local-pi", "inverse", "lmpc", "nmpc")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--runs", type=int, default=300)
    args = p.parse_args()
    scenario = load_scenario()
    marks = sorted({1, 10, 100, args.runs} - {m for m in (10, 100) if m > args.runs})
    with tempfile.TemporaryDirectory() as tmp, Ledger(Path(tmp) / "l.db") as led:
        writes: list[float] = []
        for run in range(1, args.runs + 1):
            rec = led.begin_run(scenario, [VendorEntry(n, "verified") for n in NAMES])
            for h in range(12):
                scores = {n: Score(n, 0.01 * h, 0.0, 0.0, 0, (), True, "") for n in NAMES}
                t0 = time.perf_counter()
                rec.horizon(HorizonRecord(h, 0.5 * h, 0.5 * h + 0.5, "lmpc", scores, "lmpc"),
                            [Event(250 * h, 0.5 * h, "handover", "lmpc", "from local-pi")],
                            [Payment("lmpc", 0.5, 5.0, 2.5, "USD")], {})
                writes.append(time.perf_counter() - t0)
            rec.end("finished")
            if run in marks:
                t0 = time.perf_counter()
                led.histories()
                read_ms = 1e3 * (time.perf_counter() - t0)
                print(f"{run:5d} runs: history read {read_ms:6.2f} ms; one horizon's write, "
                      f"median so far {1e3 * statistics.median(writes):.3f} ms")


if __name__ == "__main__":
    main()
