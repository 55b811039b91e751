"""The figures of docs/calibration.md, "What vendors get": each scenario of benchmarks/oracle.py
run twice into one fresh ledger with ``calibrate = true`` and ``vendor_model = "calibrated"``.
The first run has no calibrated run to take gains from, so its vendors get the nominal model
and it records its gains; the second hands its vendors the model with those gains.

    python benchmarks/vendor_model.py [--only FILE]

Per scenario and run: the model the vendors were given, the platform's whole-run total, each
reference vendor's total alone, the agreement with the oracle, and the site faults the site's
checks found while the modified inverse ran alone (on the noise-free plant every one is a
false alarm: the scenarios inject no fault). Every figure is a simulated
run's, the same on any machine (sandboxed vendors, CPU-time budgets).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from oracle import SCENARIOS, VENDORS, scenario  # benchmarks/oracle.py, beside this file

from cloudapc.ledger import Ledger
from cloudapc.runtime import compete

EXTRA = '\n[selector]\ncalibrate = true\nvendor_model = "calibrated"\n'


def main(argv: list[str]) -> None:
    names = [argv[argv.index("--only") + 1]] if "--only" in argv else SCENARIOS
    print("| scenario | vendors given | platform | " + " | ".join(f"{v} alone" for v in VENDORS)
          + " | agreement | site faults, inverse alone |")
    print("|---|---|---|" + "---|" * len(VENDORS) + "---|---|")
    for name in names:
        with tempfile.TemporaryDirectory() as tmp, Ledger(Path(tmp) / "ledger.db") as ledger:
            for _ in range(2):
                c = compete(scenario(name, EXTRA), VENDORS, alone=True, ledger=ledger)
                gains = c.vendor_model.gains
                given = ("nominal" if gains is None else "calibrated: " + ", ".join(
                    f"{n} {g:.4f}" for n, g in gains.items()))
                agreement = c.platform.agreement
                print(f"| {name.removesuffix('.toml')} | {given} | "
                      f"{c.platform.sse_total:.5f} | "
                      + " | ".join(f"{c.alone[v].sse_total:.5f}" for v in VENDORS)
                      + f" | {'-' if agreement is None else f'{agreement:.0%}'} | "
                      f"{c.alone['inverse'].count('site-fault')} |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
