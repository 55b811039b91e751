"""Time to verdict: tick each named plugin's sandbox directly, as the runtime does, until it gets
a verdict, and print one JSON line per plugin with the verdict and how long the platform waited
for it (from the tick sent to the verdict returned, the sandbox's killing included).

    CLOUDAPC_STORE=<fixtures' store> python verdict_probe.py SCENARIO NAME...

Not a test module: ``test_sandbox_hostile.py`` runs it in a subprocess, so that the fixture
plugins are never imported into the test process.
"""

from __future__ import annotations

import json
import sys
import time

from cloudapc.market import SandboxSession, SandboxSettings, find_plugin
from cloudapc.protocol import Observation
from cloudapc.runtime import scenario_spec, tick_budget
from cloudapc.scenarios import load_scenario
from cloudapc.wire import Tick

FIRST_K = 250  # the fixtures take the plant here in a competition, and misbehave from 255 on
LAST_K = 320


def probe(name: str, scenario_path: str) -> dict[str, object]:
    scenario = load_scenario(scenario_path)
    spec = scenario_spec(scenario)
    budget = tick_budget(scenario)
    y = tuple(s.nominal for s in spec.outputs)
    u = tuple(s.nominal for s in spec.inputs)
    session = SandboxSession(find_plugin(name), len(spec.inputs), SandboxSettings())
    session.start(spec)
    out: dict[str, object] = {"name": name, "verdict": None, "k": None, "seconds": None,
                              "deadline_s": budget.cpu_s, "backstop_s": budget.wall_s,
                              "detail": "", "worst_good_tick_s": 0.0, "worst_good_cpu_s": None}
    try:
        for k in range(FIRST_K, LAST_K):
            obs = Observation(k=k, t=k * spec.dt, y=y, r=y, u_prev=u)
            t0 = time.monotonic()
            session.submit(Tick(k=k, shadow=obs, real=obs,
                                mode="handover" if k == FIRST_K else "step"), budget)
            result = session.collect()
            waited = time.monotonic() - t0
            if result.verdict is not None:
                out.update(verdict=result.verdict, k=k, seconds=waited,
                           detail=result.detail[:200])
                break
            out["worst_good_tick_s"] = max(waited, out["worst_good_tick_s"])  # type: ignore[type-var]
            if result.cpu_ns is not None:
                out["worst_good_cpu_s"] = max(result.cpu_ns / 1e9,
                                              out["worst_good_cpu_s"] or 0.0)  # type: ignore[type-var]
    finally:
        session.close()
    return out


def main(argv: list[str]) -> int:
    scenario_path, *names = argv
    for name in names:
        print(json.dumps(probe(name, scenario_path)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
