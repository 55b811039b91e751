"""Regenerate the golden closed-loop trajectories: ``python tests/data/make_golden.py``.

Run it only after a change that is meant to alter the controllers' behaviour, and say why in the
commit; ``tests/runtime/test_runtime_golden.py`` fails on any other change of a trajectory.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cloudapc.runtime import open_sessions, run, scenario_spec
from cloudapc.scenarios import load_scenario

HERE = Path(__file__).parent
CONTROLLERS = ("local-pi", "inverse", "lmpc", "nmpc")
EVERY = 5  # keep every 5th sample: small fixture, still catches any change of shape


def trajectories() -> dict[str, np.ndarray]:
    scenario = load_scenario(HERE / "short.toml")
    spec = scenario_spec(scenario)
    out = {}
    for name in CONTROLLERS:
        r = run(scenario, open_sessions([name], spec), initial=name, compete=False)
        out[f"{name}_y"] = r.y[::EVERY]
        out[f"{name}_u"] = r.u[::EVERY]
    return out


if __name__ == "__main__":
    np.savez_compressed(HERE / "golden_short.npz", **trajectories())
    print(f"wrote {HERE / 'golden_short.npz'}")
