"""Honest controllers judged on the real plant (docs/ratings.md, "Judged on the real plant").

Each reference vendor competes alone against the local PI, so that it holds the plant from the
second horizon on, and every horizon it drove is judged: its real index against its shadow's,
the local PI's shadow and the floor. Prints one line per vendor-horizon, then the range of the
real/shadow ratio over those above the floor, and how many were flagged.

    python benchmarks/judge_ratios.py [SCENARIO.toml ...]   (default: the case study and the
                                                             tests' two traces)
"""

from __future__ import annotations

import sys
from pathlib import Path

from cloudapc.runtime import close_sessions, open_sessions, run, scenario_spec
from cloudapc.scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = [None, ROOT / "tests" / "data" / "setpoint_changes.toml",
           ROOT / "tests" / "data" / "short.toml"]


def main(paths: list[Path | None]) -> int:
    ratios, flagged, at_rest = [], 0, 0
    for path in paths:
        scenario = load_scenario(path)
        for vendor in ("inverse", "lmpc", "nmpc"):
            sessions = open_sessions([vendor], scenario_spec(scenario))
            try:
                result = run(scenario, sessions)
            finally:
                close_sessions(sessions)
            for h in result.horizons:
                for j in h.judged:
                    ratio = j.real / j.predicted if j.predicted > 0 else float("inf")
                    above = j.real > j.floor
                    print(f"{scenario.name:<18} {vendor:<8} h{h.index:<3} real {j.real:.4g} "
                          f"shadow {j.predicted:.4g} ratio {ratio:.3f} local PI {j.yardstick:.4g}"
                          f" floor {j.floor:.2g}{'' if above else ' (at rest)'}"
                          f"{' FLAGGED' if j.flagged else ''}")
                    flagged += j.flagged
                    if above:
                        ratios.append(ratio)
                    else:
                        at_rest += 1
    if ratios:
        print(f"{len(ratios) + at_rest} vendor-horizons; above the floor ({len(ratios)}): "
              f"ratio {min(ratios):.3f} to {max(ratios):.3f}; at rest {at_rest}; "
              f"flagged {flagged}")
    return 0


if __name__ == "__main__":
    sys.exit(main([Path(a) for a in sys.argv[1:]] or DEFAULT))
