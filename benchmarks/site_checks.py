"""What the site's fault detection and the selector's disturbance observer cost per sample.

    python3 benchmarks/site_checks.py [--repeat N]

Times, side by side in one run, the per-sample calls the competition loop makes on top of the
controllers: the sensor check (``SiteMonitor.sensors``), the actuator read-back check, the fault
injector's reading, and the observer's predict + correct (only with ``disturbance_measured =
false``); and, for scale, one sample of the whole in-process case study (platform run, every
controller in shadow). Medians over ``--repeat`` passes of 3000 samples each.
"""

from __future__ import annotations

import argparse
import statistics
import time

from cloudapc.model import get_plant
from cloudapc.observer import DisturbanceObserver
from cloudapc.runtime import Hosting, close_sessions, open_sessions, run, scenario_spec
from cloudapc.scenarios import load_scenario
from cloudapc.site import FaultInjector, SiteMonitor


def per_call_ns(fn, n: int) -> float:  # type: ignore[no-untyped-def]
    t0 = time.perf_counter_ns()
    for _ in range(n):
        fn()
    return (time.perf_counter_ns() - t0) / n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    m = get_plant("surge-tank")
    sc = load_scenario()
    u, d, y = m.u_nominal.tolist(), m.d_nominal.tolist(), m.x_nominal.tolist()
    n = 3000
    rows: dict[str, list[float]] = {"sensors": [], "actuators": [], "injector": [],
                                    "observer": [], "case-study sample": []}
    for _ in range(args.repeat):
        mon = SiteMonitor(m, 0.05, 5)
        mon.first(y)
        rows["sensors"].append(per_call_ns(lambda mon=mon: mon.sensors(y, u, d), n))
        rows["actuators"].append(per_call_ns(lambda mon=mon: mon.actuators(u, u), n))
        inj = FaultInjector(m, sc.faults)
        rows["injector"].append(per_call_ns(lambda inj=inj: inj.read(0, y), n))
        obs = DisturbanceObserver(m)

        def observe(obs: DisturbanceObserver = obs) -> None:
            obs.predict(u)
            obs.correct(y)
        rows["observer"].append(per_call_ns(observe, n))
        sessions = open_sessions(["inverse", "lmpc", "nmpc"], scenario_spec(sc),
                                 Hosting(in_process=True))
        try:
            t0 = time.perf_counter_ns()
            run(sc, sessions)
            rows["case-study sample"].append((time.perf_counter_ns() - t0) / sc.n_samples)
        finally:
            close_sessions(sessions)
    whole = statistics.median(rows["case-study sample"])
    print(f"median of {args.repeat} passes, per sample")
    for name, values in rows.items():
        med = statistics.median(values)
        print(f"  {name:18s} {med / 1000:8.1f} us  ({100 * med / whole:5.2f} % of a case-study "
              f"sample)")


if __name__ == "__main__":
    main()
