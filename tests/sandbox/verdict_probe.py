"""Time to verdict: tick each named plugin's sandbox directly, as the runtime does, until it gets
a verdict, and print one JSON line per plugin with the verdict and how long the platform waited
for it (from the tick sent to the verdict returned, the sandbox's killing included).

    PYTHONPATH=<fixture folder> python verdict_probe.py SCENARIO NAME...

Not a test module: ``test_sandbox_hostile.py`` runs it in a subprocess, so that the fixture
plugins are never installed into the test process.
"""

from __future__ import annotations

import json
import sys
import time

from cloudapc.market import SandboxSession, SandboxSettings, find_plugin
from cloudapc.protocol import Observation
from cloudapc.runtime import scenario_spec
from cloudapc.scenarios import load_scenario
from cloudapc.wire import Tick

FIRST_K = 250  # the fixtures take the plant here in a competition, and misbehave from 255 on
LAST_K = 320


def probe(name: str, scenario_path: str) -> dict[str, object]:
    scenario = load_scenario(scenario_path)
    spec = scenario_spec(scenario)
    deadline_s = scenario.deadline_s
    y = tuple(s.nominal for s in spec.outputs)
    u = tuple(s.nominal for s in spec.inputs)
    session = SandboxSession(find_plugin(name), len(spec.inputs), SandboxSettings())
    session.start(spec)
    worst_ok = 0.0
    try:
        for k in range(FIRST_K, LAST_K):
            obs = Observation(k=k, t=k * spec.dt, y=y, r=y, u_prev=u)
            t0 = time.monotonic()
            session.submit(Tick(k=k, shadow=obs, real=obs,
                                mode="handover" if k == FIRST_K else "step"))
            result = session.collect(time.monotonic() + deadline_s)
            waited = time.monotonic() - t0
            if result.verdict is not None:
                return {"name": name, "verdict": result.verdict, "k": k, "seconds": waited,
                        "deadline_s": deadline_s, "detail": result.detail[:200],
                        "worst_good_tick_s": worst_ok}
            worst_ok = max(worst_ok, waited)
    finally:
        session.close()
    return {"name": name, "verdict": None, "k": None, "seconds": None, "deadline_s": deadline_s,
            "detail": "", "worst_good_tick_s": worst_ok}


def main(argv: list[str]) -> int:
    scenario_path, *names = argv
    for name in names:
        print(json.dumps(probe(name, scenario_path)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
