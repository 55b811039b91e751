"""The plant spec a vendor receives, derived from the plant model (one model, one source)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from cloudapc.model.base import PlantModel, Signal
from cloudapc.protocol import (
    LinearModelSpec,
    NonlinearModelSpec,
    ParameterSpec,
    PlantSpec,
    SignalSpec,
    Weights,
)


def _signal(s: Signal) -> SignalSpec:
    return SignalSpec(name=s.name, unit=s.unit, nominal=s.nominal, min=s.lo, max=s.hi,
                      description=s.description)


def _matrix(m: np.ndarray) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in np.atleast_2d(m))


def plant_spec(
    model: PlantModel, W_e: Sequence[float], W_u: Sequence[float] | None = None,
    price: float = 0.0, gains: Mapping[str, float] | None = None,
) -> PlantSpec:
    """The spec of the nominal ``model`` (any input-gain mismatch is the plant's secret), or,
    with ``gains`` (input name: gain), of the model the site calibrated (docs/calibration.md):
    every named input acts ``gain`` times as strongly, the linear model is taken at the
    calibrated model's equilibrium (the nominal input divided by its gain) and each gain is
    a parameter ``gain_<input>`` too."""
    if model.input_gains is not None:
        raise ValueError("hand vendors the nominal model, not the mismatched plant")
    extra: tuple[ParameterSpec, ...] = ()
    inputs = tuple(_signal(s) for s in model.inputs)
    if gains:
        g = [float(gains.get(s.name, 1.0)) for s in model.inputs]
        unknown = sorted(set(gains) - {s.name for s in model.inputs})
        if unknown:
            raise ValueError(f"plant {model.name!r} has no input {', '.join(unknown)}")
        model = model.with_input_gains(g)  # refuses a gain that is not a positive number
        u0 = [u / gi for u, gi in zip(model.u_nominal.tolist(), g, strict=True)]
        inputs = tuple(i.model_copy(update={"nominal": v}) for i, v in zip(inputs, u0, strict=True))
        extra = tuple(ParameterSpec(name=f"gain_{name}", unit="1", value=float(v),
                                    description=f"the site's calibrated gain of {name}: the "
                                    "plant receives this many times the input")
                      for name, v in gains.items())
        lin = model.linearise(u0=u0)
    else:
        lin = model.linearise()
    w_u = [0.0] * model.n_u if W_u is None else list(W_u)
    if len(W_e) != model.n_y or len(w_u) != model.n_u:
        raise ValueError(f"W_e needs {model.n_y} weights and W_u {model.n_u}")
    return PlantSpec(
        plant=model.name,
        title=model.title,
        time_unit=model.time_unit,
        dt=model.dt,
        states=tuple(_signal(s) for s in model.states),
        inputs=inputs,
        outputs=tuple(_signal(s) for s in model.outputs),
        disturbances=tuple(_signal(s) for s in model.disturbances),
        output_states=model.output_states,
        parameters=tuple(ParameterSpec(name=p.name, unit=p.unit, value=p.value,
                                       description=p.description) for p in model.parameters)
        + extra,
        rate_limits=tuple(float(r) for r in model.rate_limits),
        min_bandwidth=model.min_bandwidth,
        weights=Weights(W_e=tuple(float(w) for w in W_e), W_u=tuple(float(w) for w in w_u),
                        price=price),
        linear=LinearModelSpec(A=_matrix(lin.A), B=_matrix(lin.B), G_d=_matrix(lin.G_d),
                               C=_matrix(lin.C), D=_matrix(lin.D), x0=tuple(lin.x0.tolist()),
                               u0=tuple(lin.u0.tolist()), d0=tuple(lin.d0.tolist())),
        nonlinear=NonlinearModelSpec(function=model.casadi_rhs.serialize()),
    )
