"""Scenario files (TOML): plant, duration, horizon, mismatch and traces, with the settings
sections of ``settings.py`` ([selector], [site], [[faults]], [[constraints]])."""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from cloudapc.model import PlantModel, get_plant
from cloudapc.protocol import ConstraintsUpdate
from cloudapc.scenarios.settings import (
    ConstraintChange,
    FaultSpec,
    Number,
    SelectorSettings,
    SiteSettings,
)

DEFAULT_SCENARIO = "case_study.toml"

#: Piecewise-constant trace: ``[[time, value], ...]``, times increasing from 0.
Trace = list[tuple[float, float]]

#: Performance weights a plant publishes when the scenario names none (seed 4.5: W_e = Q).
DEFAULT_W_E: dict[str, tuple[float, ...]] = {"surge-tank": (1e-3, 1.0)}
#: The weight of an output's excursion past its hard bound, squared, per sample: the seed's MPC
#: slack penalty Psi (section 4.3, in the units of W_e), for a plant whose scenario names none.
DEFAULT_PSI = 1e7


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message says where and what to change."""


#: More samples than this would not fit a run in memory (1e7 samples of 0.002 h is 2.3 years).
MAX_SAMPLES = 10_000_000


#: Seconds per plant time unit, to turn the sample time into a wall-clock deadline.
SECONDS = {"s": 1.0, "min": 60.0, "h": 3600.0}


class Scenario(BaseModel):
    """A validated scenario. Time is in the plant's time unit (hours for the surge tank)."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1)
    description: str = ""
    plant: str = "surge-tank"
    duration_h: Number = Field(gt=0)
    horizon_h: Number = Field(gt=0)
    mismatch: dict[str, float] = Field(default_factory=dict)
    disturbances: dict[str, Trace] = Field(default_factory=dict)
    setpoints: dict[str, Trace] = Field(default_factory=dict)
    selector: SelectorSettings = Field(default_factory=SelectorSettings)
    site: SiteSettings = Field(default_factory=SiteSettings)
    constraints: list[ConstraintChange] = Field(default_factory=list)
    faults: list[FaultSpec] = Field(default_factory=list)
    #: False: the selector estimates the disturbance with an observer (seed 3.2,
    #: docs/case-study.md)
    disturbance_measured: bool = True
    #: True: vendors see the spec and every message in scaled units (seed 3.1, docs/scaling.md)
    scale_for_vendors: bool = False

    @field_validator("disturbances", "setpoints")
    @classmethod
    def _traces_in_time(cls, traces: dict[str, Trace]) -> dict[str, Trace]:
        for name, trace in traces.items():
            if not trace:
                raise ValueError(f"trace {name!r} is empty; give at least [[0.0, value]]")
            if not all(math.isfinite(t) and math.isfinite(v) for t, v in trace):
                raise ValueError(f"trace {name!r} holds a non-finite number")
            if trace[0][0] != 0.0:
                raise ValueError(f"trace {name!r} must start at time 0.0, not {trace[0][0]}")
            for (t0, _), (t1, _) in zip(trace, trace[1:], strict=False):
                if not t1 > t0:
                    raise ValueError(f"trace {name!r} is not sorted in time: {t1} after {t0}")
        return traces

    @model_validator(mode="after")
    def _fits_the_plant(self) -> Scenario:
        plant = get_plant(self.plant)
        _check_traces(plant, "disturbances", self.disturbances, plant.disturbances)
        _check_traces(plant, "setpoints", self.setpoints, plant.outputs)
        inputs = {s.name for s in plant.inputs}
        for name, gain in self.mismatch.items():
            if name not in inputs:
                raise ValueError(f"mismatch: plant {plant.name!r} has no input {name!r} "
                                 f"(inputs: {', '.join(sorted(inputs))})")
            if not (math.isfinite(gain) and gain > 0):
                raise ValueError(f"mismatch.{name}: a gain must be a positive number")
        steps = self.horizon_h / plant.dt
        if abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
            raise ValueError(f"horizon_h = {self.horizon_h} is not a whole number of samples "
                             f"of {plant.dt} {plant.time_unit}")
        if self.duration_h / plant.dt > MAX_SAMPLES:
            raise ValueError(f"duration_h = {self.duration_h} is more than {MAX_SAMPLES} "
                             f"samples of {plant.dt} {plant.time_unit}")
        horizons = self.duration_h / self.horizon_h
        if abs(horizons - round(horizons)) > 1e-6 or round(horizons) < 1:
            raise ValueError(f"duration_h = {self.duration_h} is not a whole number of "
                             f"horizons of {self.horizon_h}")
        _check_constraints(plant, self.constraints)
        _check_faults(plant, self.faults, self.duration_h)
        if self.site.calibrate is None:  # the site reads its own settings only
            self.site.calibrate = self.selector.calibrate
        sel = self.selector
        if sel.W_e is not None and len(sel.W_e) != plant.n_y:
            raise ValueError(f"selector.W_e needs {plant.n_y} weights, one per output")
        if sel.W_u is not None and len(sel.W_u) != plant.n_u:
            raise ValueError(f"selector.W_u needs {plant.n_u} weights, one per input")
        if sel.Psi is not None and len(sel.Psi) != plant.n_y:
            raise ValueError(f"selector.Psi needs {plant.n_y} weights, one per output")
        if sel.resync_shadows and not plant.all_measured():
            raise ValueError("selector.resync_shadows needs every state measured")
        if self.scale_for_vendors:
            for sig in (*plant.states, *plant.inputs, *plant.disturbances):
                if not (math.isfinite(sig.lo) and math.isfinite(sig.hi) and sig.hi > sig.lo):
                    raise ValueError(f"scale_for_vendors: {sig.name} has no finite range "
                                     f"[{sig.lo}, {sig.hi}] to scale onto [0, 1]")
        return self

    # -- derived --------------------------------------------------------------------------
    @property
    def model(self) -> PlantModel:
        return get_plant(self.plant)

    @property
    def n_samples(self) -> int:
        return round(self.duration_h / self.model.dt)

    @property
    def horizon_samples(self) -> int:
        return round(self.horizon_h / self.model.dt)

    @property
    def deadline_s(self) -> float:
        """The tick deadline in seconds: the site's, or 1 % of the sample time."""
        if self.site.deadline_ms is not None:
            return self.site.deadline_ms / 1000.0
        return 0.01 * self.model.dt * self.seconds_per_time_unit

    @property
    def backstop_s(self) -> float:
        """The wall clock a tick may take in simulated time before it is a ``timeout`` whatever
        CPU time it spent (a sleep, a deadlock): far above any honest tick."""
        if self.site.backstop_ms is not None:
            return max(self.site.backstop_ms / 1000.0, self.deadline_s)
        return max(1.0, 10.0 * self.deadline_s)

    @property
    def sample_hours(self) -> float:
        """One sample in hours, the unit prices are quoted in."""
        return self.model.dt * self.seconds_per_time_unit / 3600.0

    @property
    def seconds_per_time_unit(self) -> float:
        try:
            return SECONDS[self.model.time_unit]
        except KeyError:
            raise ScenarioError(f"plant {self.plant!r} keeps time in {self.model.time_unit!r}; "
                                f"known units: {', '.join(SECONDS)}") from None

    @property
    def W_e(self) -> tuple[float, ...]:
        if self.selector.W_e is not None:
            return tuple(self.selector.W_e)
        return DEFAULT_W_E.get(self.plant, (1.0,) * self.model.n_y)

    @property
    def Psi(self) -> tuple[float, ...]:
        if self.selector.Psi is not None:
            return tuple(self.selector.Psi)
        return (DEFAULT_PSI,) * self.model.n_y

    @property
    def W_u(self) -> tuple[float, ...]:
        if self.selector.W_u is not None:
            return tuple(self.selector.W_u)
        return (0.0,) * self.model.n_u

    def limits_from(self, k: int) -> ConstraintsUpdate | None:
        """The MV limits that take effect at sample ``k``, if a change does (else None)."""
        dt = self.model.dt
        due = [c for c in self.constraints if round(c.t_h / dt) == k]
        if not due:
            return None
        model = self.model
        lo, hi, du = model.u_min.tolist(), model.u_max.tolist(), model.du_max.tolist()
        for c in self.constraints:  # every change up to and including k, in order
            if round(c.t_h / dt) > k:
                break
            for target, values in ((lo, c.u_min), (hi, c.u_max), (du, c.du_max)):
                for name, value in values.items():
                    target[model.index("inputs", name)] = value
        return ConstraintsUpdate(u_min=tuple(lo), u_max=tuple(hi), du_max=tuple(du))

    def input_gains(self) -> tuple[float, ...]:
        return tuple(self.mismatch.get(s.name, 1.0) for s in self.model.inputs)

    @property
    def true_plant(self) -> PlantModel:
        """The real plant of a simulated run: the model with the scenario's mismatch (the
        model itself where there is none)."""
        gains = self.input_gains()
        model = self.model
        return model.with_input_gains(gains) if any(g != 1.0 for g in gains) else model

    def disturbance_samples(self) -> np.ndarray:
        """``d (N, n_d)``: each disturbance at every sample time, nominal where not given."""
        p = self.model
        return _sample(self.disturbances, p.disturbances, self.n_samples, p.dt)

    def setpoint_samples(self) -> np.ndarray:
        """``r (N + 1, n_y)``: each set-point at every sample time, nominal where not given."""
        p = self.model
        return _sample(self.setpoints, p.outputs, self.n_samples + 1, p.dt)


def _check_constraints(plant: PlantModel, changes: list[ConstraintChange]) -> None:
    times = [c.t_h for c in changes]
    if times != sorted(times):
        raise ValueError("constraints: the changes must be sorted in time")
    lo, hi = plant.u_min.tolist(), plant.u_max.tolist()
    for c in changes:
        for what in ("u_min", "u_max", "du_max"):
            for name, value in getattr(c, what).items():
                i = plant.index("inputs", name)
                if what != "du_max" and not (plant.inputs[i].lo <= value <= plant.inputs[i].hi):
                    raise ValueError(f"constraints at t = {c.t_h}: {what}.{name} = {value} lies "
                                     f"outside the plant's bounds [{plant.inputs[i].lo}, "
                                     f"{plant.inputs[i].hi}]")
        for name, value in c.u_min.items():
            lo[plant.index("inputs", name)] = value
        for name, value in c.u_max.items():
            hi[plant.index("inputs", name)] = value
        if any(a > b for a, b in zip(lo, hi, strict=True)):
            raise ValueError(f"constraints at t = {c.t_h}: a u_min above its u_max")


def _check_faults(plant: PlantModel, faults: list[FaultSpec], duration_h: float) -> None:
    for f in faults:
        where = f"faults ({f.kind} at t = {f.start_h})"
        if f.start_h >= duration_h:
            raise ValueError(f"{where}: starts after the run ends at {duration_h}")
        if f.signal is None:
            continue
        kind = "inputs" if f.kind == "actuator-stuck" else "outputs"
        names = [s.name for s in getattr(plant, kind)]
        if f.signal not in names:
            raise ValueError(f"{where}: plant {plant.name!r} has no {kind[:-1]} {f.signal!r} "
                             f"(its {kind}: {', '.join(names)})")
        if f.kind == "actuator-stuck" and f.value is not None:
            sig = plant.inputs[names.index(f.signal)]
            if not sig.lo <= f.value <= sig.hi:
                raise ValueError(f"{where}: value {f.value} lies outside {f.signal}'s bounds "
                                 f"[{sig.lo}, {sig.hi}]")


def _check_traces(plant: PlantModel, where: str, traces: dict[str, Trace], signals) -> None:  # type: ignore[no-untyped-def]
    known = {s.name: s for s in signals}
    for name, trace in traces.items():
        if name not in known:
            raise ValueError(f"{where}: plant {plant.name!r} has no signal {name!r} here "
                             f"(known: {', '.join(known)})")
        s = known[name]
        for t, v in trace:
            if not (s.lo <= v <= s.hi):
                raise ValueError(f"{where}.{name}: {v} at t = {t} lies outside the plant's "
                                 f"bounds [{s.lo}, {s.hi}] {s.unit}")


def _sample(traces: dict[str, Trace], signals, n: int, dt: float) -> np.ndarray:  # type: ignore[no-untyped-def]
    t = np.arange(n) * dt
    out = np.empty((n, len(signals)))
    for j, s in enumerate(signals):
        trace = traces.get(s.name, [(0.0, s.nominal)])
        times = np.array([p[0] for p in trace])
        values = np.array([p[1] for p in trace])
        # the value in force at t: the last change at or before t (tolerant to rounding of k*dt)
        idx = np.searchsorted(times, t + 1e-9 * dt, side="right") - 1
        out[:, j] = values[idx]
    return out


def _one_line(err: ValidationError) -> str:
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"])
    msg = first["msg"].removeprefix("Value error, ")
    if first["type"] == "extra_forbidden":
        msg = "unknown key (check its spelling against docs/scenarios.md)"
    more = f" (and {err.error_count() - 1} more)" if err.error_count() > 1 else ""
    return f"{loc}: {msg}{more}" if loc else f"{msg}{more}"


def parse_scenario(text: str, source: str = "<scenario>") -> Scenario:
    """Parse and validate TOML text; a :class:`ScenarioError` names the source and the problem."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(f"{source}: {_one_line(exc)}") from None
    except ValueError as exc:  # an unknown plant, raised before field checks
        raise ScenarioError(f"{source}: {exc}") from None


def load_scenario(path: str | Path | None = None) -> Scenario:
    """The scenario in ``path``, or the embedded case study of the seed when ``path`` is None."""
    if path is None:
        text = resources.files("cloudapc.scenarios").joinpath(DEFAULT_SCENARIO).read_text()
        return parse_scenario(text, f"embedded {DEFAULT_SCENARIO}")
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{p}: no such scenario file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{p}: cannot read the scenario: {exc}") from None
    return parse_scenario(text, str(p))
