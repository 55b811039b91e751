"""The QP solver's own solve time against the wall time of a whole MPC step, on the case study.

    python benchmarks/mpc_solver.py

Runs each MPC vendor alone on the embedded case study, in process (so that its solver can be
read), and reports the median and p99 of the wall time of a tick (as the platform sees it) next
to the solver's own solve time (DAQP's or OSQP's, solver-internal, STYLE.md 6), and the
solver's status counts.
"""

from __future__ import annotations

import numpy as np

from cloudapc.runtime import Hosting, open_sessions, run, scenario_spec
from cloudapc.scenarios import load_scenario


def main() -> None:
    scenario = load_scenario()
    spec = scenario_spec(scenario)
    print(f"{'controller':10s} {'step median ms':>15s} {'step p99 ms':>12s} "
          f"{'QP median ms':>15s} {'QP p99 ms':>12s}  statuses")
    for name in ("lmpc", "nmpc"):
        sessions = open_sessions([name], spec, Hosting(in_process=True))  # to read its solver
        result = run(scenario, sessions, initial=name, compete=False)
        step = np.array(result.timings_ns[name]["tick"]) / 1e6
        mpc = sessions[1].controller.loops["real"].mpc  # type: ignore[attr-defined]
        qp = np.array(mpc.solve_times_s) * 1e3
        print(f"{name:10s} {np.median(step):15.3f} {np.percentile(step, 99):12.3f} "
              f"{np.median(qp):15.3f} {np.percentile(qp, 99):12.3f}  {dict(mpc.statuses)}")


if __name__ == "__main__":
    main()
