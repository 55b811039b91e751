"""Shared by the prediction tests: the trace files, scenario variants, in-process hosting and
the real ``cloudapc-market`` as a subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from cloudapc.market import SandboxSettings
from cloudapc.market.trust import Admission, TrustStore
from cloudapc.predict import PredictionPlan, load_trace
from cloudapc.runtime import Hosting
from cloudapc.scenarios import Scenario, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
DATA = HERE / "data"
SHORT_TRACE = DATA / "short_trace.toml"          # 1 h, two horizons of 0.5 h
CASE_TRACE = DATA / "case_study_trace.toml"      # the case study's own r and d, 6 h

#: the case study's plant and horizon; the selector section is filled in by each test
SCENARIO = """
name = "predict-test"
plant = "surge-tank"
duration_h = 1.0
horizon_h = 0.5

[mismatch]
q_w = 1.1

[selector]
{selector}
"""


def scenario(selector: str = "") -> Scenario:
    """A scenario with the given ``[selector]`` lines (its mismatch must not matter)."""
    return parse_scenario(SCENARIO.format(selector=selector), "predict-test")


def short_plan(selector: str = "") -> PredictionPlan:
    return load_trace(SHORT_TRACE, scenario(selector))


def case_plan() -> PredictionPlan:
    return load_trace(CASE_TRACE, load_scenario())


def in_process() -> Hosting:
    """Verified plugins, called in this process: the quick way for the policy's tests."""
    return Hosting(in_process=True, sandbox=SandboxSettings(admission=Admission(TrustStore.load())))


def env() -> dict[str, str]:
    """Wide, plain output, so that a line is never wrapped or coloured."""
    return {**os.environ, "COLUMNS": "500", "NO_COLOR": "1", "TERM": "dumb"}


def cli(*args: object, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    """``cloudapc-market ARGS`` in a fresh process."""
    return subprocess.run([sys.executable, "-m", "cloudapc.cli", *(str(a) for a in args)],
                          cwd=ROOT, env=env(), capture_output=True, text=True, timeout=timeout)


def one_line_error(p: subprocess.CompletedProcess[str], *needles: str) -> str:
    assert p.returncode == 2, p.stdout + p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("cloudapc-market: error: ") and "Traceback" not in p.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]
