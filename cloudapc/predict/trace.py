"""Trace files (TOML): the predetermined reference and disturbance a prediction runs on.

A trace file holds only what the future looks like (``duration_h``, ``[setpoints]``,
``[disturbances]``, optionally ``name`` and ``description``); the scenario supplies the plant,
the evaluation horizon, the selector's policy and the site's settings. Both are checked together
by building the nominal scenario the prediction runs: the scenario schema's own validators
(traces in time, within the plant's bounds, a whole number of horizons) do the work, so a trace
file is held to exactly the rules of a scenario's traces.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from cloudapc.scenarios import Scenario, ScenarioError
from cloudapc.scenarios.schema import Trace, _one_line
from cloudapc.scenarios.settings import Number


class TraceError(ScenarioError):
    """A trace file that cannot be used; the message names the file, the key and the problem."""


class TraceFile(BaseModel):
    """The keys a trace file may hold; their values are checked against the scenario's plant."""

    model_config = ConfigDict(extra="forbid")

    name: str | None = Field(default=None, min_length=1)
    description: str = ""
    duration_h: Number = Field(gt=0, description="a whole number of the scenario's horizons")
    setpoints: dict[str, Trace] = Field(default_factory=dict)
    disturbances: dict[str, Trace] = Field(default_factory=dict)


@dataclass(frozen=True)
class PredictionPlan:
    """A trace checked against a scenario. ``scenario`` is what the prediction runs: the base
    scenario's plant, horizon, selector and site settings with the trace's duration and signals,
    and nothing of the real plant (no mismatch, no injected faults, no constraint changes)."""

    name: str
    description: str
    source: str
    base: Scenario
    scenario: Scenario


#: What the derived scenario must not take from the base: it describes the real plant's run.
_REAL_PLANT_ONLY = {"mismatch": {}, "faults": [], "constraints": [], "disturbance_measured": True}


def plan_prediction(trace: TraceFile, base: Scenario, source: str) -> PredictionPlan:
    """The nominal scenario for ``trace`` on ``base``; :class:`TraceError` names ``source``."""
    name = trace.name or Path(source).stem or "trace"
    data = base.model_dump()
    data.update({k: v for k, v in _REAL_PLANT_ONLY.items() if k in Scenario.model_fields})
    data.update(name=name, description=trace.description or f"prediction on {name}",
                duration_h=trace.duration_h, setpoints=trace.setpoints,
                disturbances=trace.disturbances)
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        raise TraceError(f"{source}: {_one_line(exc)} (against scenario {base.name!r})"
                         ) from None
    return PredictionPlan(name=name, description=trace.description, source=source, base=base,
                          scenario=scenario)


def parse_trace(text: str, base: Scenario, source: str = "<trace>") -> PredictionPlan:
    """Parse TOML text and check it against ``base``."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise TraceError(f"{source}: not valid TOML: {exc}") from None
    try:
        trace = TraceFile.model_validate(data)
    except ValidationError as exc:
        raise TraceError(f"{source}: " + _one_line(exc).replace("docs/scenarios.md",
                                                                 "docs/predict.md")) from None
    return plan_prediction(trace, base, source)


def load_trace(path: str | Path, base: Scenario) -> PredictionPlan:
    """The trace file at ``path``, checked against ``base``."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TraceError(f"{p}: no such trace file") from None
    except IsADirectoryError:
        raise TraceError(f"{p}: is a directory; give a trace file (docs/predict.md)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TraceError(f"{p}: cannot read the trace: {exc}") from None
    return parse_trace(text, base, str(p))


def trace_of(scenario: Scenario) -> TraceFile:
    """A scenario's own reference and disturbance as a trace (its run, predicted in advance)."""
    return TraceFile(name=scenario.name, description=scenario.description,
                     duration_h=scenario.duration_h, setpoints=scenario.setpoints,
                     disturbances=scenario.disturbances)
