"""The settings sections of a scenario file (``schema.py``): how the selector chooses
(``[selector]``), how the site runs its plant (``[site]``), the faults injected into a simulated
plant (``[[faults]]``) and the MV limits that change during a run (``[[constraints]]``), and the
number they are written in."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    field_validator,
    model_validator,
)

from cloudapc.indices import IndexKind


def _no_bool(v: object) -> object:
    if isinstance(v, bool):
        raise ValueError("a number is needed, not true/false")
    return v


#: A finite number (not a bool, not inf or NaN); TOML integers are welcome.
Number = Annotated[float, BeforeValidator(_no_bool), Field(allow_inf_nan=False)]


class SelectorSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")

    index: IndexKind = "sse"
    W_e: list[Annotated[Number, Field(ge=0)]] | None = Field(
        default=None, description="diagonal, one weight per output")
    W_u: list[Annotated[Number, Field(ge=0)]] | None = Field(
        default=None, description="diagonal, one weight per input")
    Psi: list[Annotated[Number, Field(gt=0)]] | None = Field(
        default=None, description="one weight per output: its excursion past a hard bound, "
        "squared, per sample, enters the index (default the seed's slack penalty, 1e7)")
    price_weight: Number = Field(default=0.0, ge=0)
    max_price: Number | None = Field(
        default=None, ge=0, description="price ceiling per hour: dearer vendors are not eligible")
    min_rating: Number | None = Field(
        default=None, ge=0, le=1, description="vendors rated below this are not eligible")
    currency: str = Field(default="USD", min_length=1, description="the currency the site pays in")
    resync_shadows: bool = False
    first: Literal["local-pi", "rating", "predict"] = Field(
        default="local-pi", description="who holds the first horizon: the local PI (the "
        "seed's), the vendor with the best ledger rating above a new vendor's, or the "
        "controller the predictive selection picks on the first horizon's plan")
    real_ratio: Number = Field(
        default=3.0, gt=1, description="the controller in control is flagged when its real "
        "index over a horizon is more than this many times its shadow's and worse than the "
        "local PI's shadow (docs/ratings.md)")
    calibrate: bool = Field(
        default=False, description="estimate the plant's uncertain input gains online from "
        "what the site measures and run the shadows on the calibrated model "
        "(docs/calibration.md); off: the shadows run on the nominal model, as in the seed")
    vendor_model: Literal["nominal", "calibrated"] = Field(
        default="nominal", description="the model vendors receive: the nominal one (the "
        "seed's), or the one the site's last calibrated run of this scenario ended with, as "
        "the ledger holds it (docs/calibration.md; needs calibrate = true)")
    oracle: bool = Field(
        default=True, description="replay each horizon by every controller on the true plant "
        "and report the shadows' agreement with it and the platform's regret (docs/oracle.md; "
        "a simulation's only, and it costs each vendor a second run of every horizon)")
    real_ratio_hard: Number | None = Field(
        default=None, gt=1, description="past this many times, checked every sample, it loses "
        "the plant at once; None: only at the horizon's end")

    @field_validator("W_e")
    @classmethod
    def _some_weight(cls, w: list[float] | None) -> list[float] | None:
        if w is not None and not any(v > 0 for v in w):
            raise ValueError("at least one output weight must be positive")
        return w

    @model_validator(mode="after")
    def _consistent(self) -> SelectorSettings:
        if self.vendor_model == "calibrated" and not self.calibrate:
            raise ValueError("vendor_model = \"calibrated\" needs calibrate = true: the site "
                             "shares the model it calibrates")
        if self.real_ratio_hard is not None and self.real_ratio_hard < self.real_ratio:
            raise ValueError(f"real_ratio_hard = {self.real_ratio_hard} is below real_ratio = "
                             f"{self.real_ratio}: the hard threshold must be the higher")
        return self


class SiteSettings(BaseModel):
    """What the site enforces on every vendor (docs/sandbox.md)."""

    model_config = ConfigDict(extra="forbid")

    deadline_ms: Number | None = Field(
        default=None, gt=0, description="the budget of one tick: CPU time the kernel counts to "
        "the vendor's whole sandbox (the plant simulated), the wall clock where the plant runs "
        "in real time; default 1 % of dt")
    backstop_ms: Number | None = Field(
        default=None, gt=0, description="wall-clock backstop of one tick in simulated time, "
        "which ends a sleep or a deadlock; default 10 x deadline_ms, at least 1 s")
    max_restarts: int = Field(default=3, ge=0, description="sandbox restarts per vendor per run")
    require_isolation: bool = False
    min_dwell_h: Number = Field(
        default=0.0, ge=0, description="least time between two handovers of the selector "
        "(a fallback to the local PI is never held back)")
    sensor_tolerance: Number = Field(
        default=0.05, gt=0, le=1, description="largest plausible gap between a measurement and "
        "the site's one-sample prediction, as a fraction of the signal's range (docs/faults.md)")
    clear_samples: int = Field(
        default=5, ge=1, description="samples a faulty signal must pass every check before the "
        "fault counts as cleared")
    calibrate: bool | None = Field(
        default=None, description="the site's own observer learns the plant's uncertain gains "
        "(its estimate of a reading it cannot trust, and of the disturbance, use them); "
        "default: as [selector] calibrate (docs/calibration.md)")
    late_share: Number = Field(
        default=0.1, gt=0, le=1, description="share of a horizon's samples the site may begin "
        "late (behind a plant in real time) within the last horizon's worth before the pace "
        "alarm hands the plant to the local PI (docs/faults.md, \"Pace\")")
    estimate_samples: int = Field(
        default=10, ge=0, description="samples the local PI may act on the site's estimate of "
        "an output it cannot read or trust; past them, and at once while the plant cannot be "
        "read at all, the site holds the last checked move until the readings are back, and "
        "the local PI starts again from them (docs/faults.md)")


FaultKind = Literal["sensor-nan", "sensor-stuck", "sensor-spike", "link-loss", "actuator-stuck"]


class FaultSpec(BaseModel):
    """A fault injected on site from ``start_h`` until ``end_h`` (docs/faults.md). Sensor faults
    name an output, actuator faults an input; a link loss names nothing."""

    model_config = ConfigDict(extra="forbid")

    kind: FaultKind
    signal: str | None = None
    start_h: Number = Field(ge=0)
    end_h: Number
    value: Number | None = Field(
        default=None, description="sensor-spike: the offset added (default a quarter of the "
        "signal's range); sensor-stuck and actuator-stuck: the value held (default the last)")

    @model_validator(mode="after")
    def _interval(self) -> FaultSpec:
        if not self.end_h > self.start_h:
            raise ValueError(f"end_h = {self.end_h} must be after start_h = "
                             f"{self.start_h}")
        if self.kind == "link-loss" and self.signal is not None:
            raise ValueError("a link-loss names no signal")
        if self.kind != "link-loss" and self.signal is None:
            raise ValueError(f"a {self.kind} fault needs signal = the "
                             f"{'input' if self.kind == 'actuator-stuck' else 'output'} it hits")
        if self.value is not None and self.kind in ("sensor-nan", "link-loss"):
            raise ValueError(f"a {self.kind} fault takes no value")
        return self


class ConstraintChange(BaseModel):
    """New MV bounds or rate limits from ``t_h`` on, for the named inputs (the others keep
    theirs). The platform passes them to every controller (the ``constraints`` verb) and the
    safety layer enforces them."""

    model_config = ConfigDict(extra="forbid")

    t_h: Number = Field(ge=0)
    u_min: dict[str, Number] = Field(default_factory=dict)
    u_max: dict[str, Number] = Field(default_factory=dict)
    du_max: dict[str, Annotated[Number, Field(gt=0)]] = Field(default_factory=dict)
