"""The floor of a case study: the QP solvers' own time against everything else.

    python benchmarks/floor.py [--scenario FILE]

Runs the default competition's five runs (the platform with the four controllers, then each
alone) one after another in process, so that the wall time is the work of one core, and splits
it: the QP solvers' own time (DAQP's ``solve_time``, summed over every solve of every MPC loop,
real and shadow; the oracle's copies are not counted), the rest of the vendors' ticks (their
observers, predictions and the QP's setting up), and the platform's own work (the plant's
simulation, the site's checks, the shadows, the selector, the oracle's bookkeeping).
"""

from __future__ import annotations

import argparse
import time

from cloudapc.runtime import Hosting, close_sessions, open_sessions, run, scenario_spec
from cloudapc.scenarios import load_scenario
from cloudapc.site import LOCAL_PI_NAME


def solver_seconds(sessions) -> float:  # type: ignore[no-untyped-def]
    total = 0.0
    for s in sessions:
        loops = getattr(getattr(s, "controller", None), "loops", {})
        total += sum(sum(loop.mpc.solve_times_s) for loop in loops.values())
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario")
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    spec = scenario_spec(scenario)
    names = ["inverse", "lmpc", "nmpc"]
    runs = [("platform", [LOCAL_PI_NAME, *names], True)]
    runs += [(n, [n], False) for n in [LOCAL_PI_NAME, *names]]
    wall = ticks = solver = 0.0
    print(f"{'run':10s} {'wall s':>8s} {'ticks s':>8s} {'QP solver s':>12s} {'platform s':>11s}")
    for label, chosen, compete in runs:
        sessions = open_sessions(chosen[1:] if compete else chosen, spec,
                                 Hosting(in_process=True))
        try:
            t0 = time.perf_counter()
            result = run(scenario, sessions, initial=chosen[0], compete=compete)
            w = time.perf_counter() - t0
        finally:
            close_sessions(sessions)
        t = sum(sum(v.get("tick", ())) for v in result.timings_ns.values()) / 1e9
        q = solver_seconds(sessions)
        print(f"{label:10s} {w:8.2f} {t:8.2f} {q:12.3f} {w - t:11.2f}")
        wall, ticks, solver = wall + w, ticks + t, solver + q
    print(f"{'all five':10s} {wall:8.2f} {ticks:8.2f} {solver:12.3f} {wall - ticks:11.2f}")
    print(f"QP solvers {solver / wall:.1%} of the wall time, the vendors' ticks "
          f"{ticks / wall:.1%}, the platform's own work {(wall - ticks) / wall:.1%}")


if __name__ == "__main__":
    main()
