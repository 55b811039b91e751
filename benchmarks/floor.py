"""The floor of a case study: the QP solvers' own time against everything else.

    python benchmarks/floor.py [--scenario FILE]

Runs the default competition's five runs (the platform with the four controllers, then each
alone) one after another in process, so that the wall time is the work of one core, and splits
it: the QP solvers' own time (DAQP's ``solve_time`` of every solve), the rest of the
controllers' verbs (``step``, ``shadow_step``, ``observe``,
``handover``: their observers, predictions and the QP's setting up), and the platform's own
work (the plant's simulation, the site's checks, the shadows, the selector, the oracle's
bookkeeping, the sessions' checks). Sandboxed, the wire and the sandboxes come on top.

In process the oracle replays only the controllers that can be deep-copied (the local PI and
inverse; an MPC holding a solver workspace cannot be, docs/oracle.md): sandboxed, it replays the
MPCs' copies too (their hosts fork them), so this floor leaves those replays out.
"""

from __future__ import annotations

import argparse
import functools
import time
from collections.abc import Callable
from typing import Any

from cloudapc.runtime import Hosting, close_sessions, open_sessions, run, scenario_spec
from cloudapc.scenarios import load_scenario
from cloudapc.sdk import qp
from cloudapc.site import LOCAL_PI_NAME

VERBS = ("step", "shadow_step", "observe", "handover")
spent = {"verbs": 0.0, "solver": 0.0}


def timed(fn: Callable[..., Any]) -> Callable[..., Any]:
    @functools.wraps(fn)
    def inner(*args: Any, **kw: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*args, **kw)
        finally:
            spent["verbs"] += time.perf_counter() - t0
    return inner


def count_solver() -> None:
    solve = qp.DaqpSolver.solve

    def inner(self: qp.DaqpSolver, *args: Any) -> qp.QPResult:
        res = solve(self, *args)
        spent["solver"] += res.solve_time_s
        return res
    qp.DaqpSolver.solve = inner  # type: ignore[method-assign]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario")
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    spec = scenario_spec(scenario)
    names = ["inverse", "lmpc", "nmpc"]
    runs = [("platform", [LOCAL_PI_NAME, *names], True)]
    runs += [(n, [n], False) for n in [LOCAL_PI_NAME, *names]]
    count_solver()
    patched: set[type] = set()
    totals = dict.fromkeys(("wall", "verbs", "solver"), 0.0)
    print(f"{'run':10s} {'wall s':>8s} {'verbs s':>8s} {'QP solver s':>12s} {'platform s':>11s}")
    for label, chosen, compete in runs:
        sessions = open_sessions(chosen[1:] if compete else chosen, spec,
                                 Hosting(in_process=True))
        for s in sessions:  # by class, so that the oracle's copies count too
            cls = type(getattr(s, "controller", None))
            if cls not in patched and cls is not type(None):
                for verb in VERBS:
                    setattr(cls, verb, timed(getattr(cls, verb)))
                patched.add(cls)
        spent.update(verbs=0.0, solver=0.0)
        try:
            t0 = time.perf_counter()
            run(scenario, sessions, initial=chosen[0], compete=compete)
            wall = time.perf_counter() - t0
        finally:
            close_sessions(sessions)
        v, q = spent["verbs"], spent["solver"]
        print(f"{label:10s} {wall:8.2f} {v:8.2f} {q:12.3f} {wall - v:11.2f}")
        for key, value in (("wall", wall), ("verbs", v), ("solver", q)):
            totals[key] += value
    wall, v, q = totals["wall"], totals["verbs"], totals["solver"]
    print(f"{'all five':10s} {wall:8.2f} {v:8.2f} {q:12.3f} {wall - v:11.2f}")
    print(f"of the wall time: the QP solvers {q / wall:.1%}, the rest of the controllers' "
          f"verbs {(v - q) / wall:.1%}, the platform's own work {(wall - v) / wall:.1%}")


if __name__ == "__main__":
    main()
