"""The plant spec as numpy arrays, the form controllers compute with."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cloudapc.protocol import ConstraintsUpdate, PlantSpec, SignalSpec


@dataclass
class SpecArrays:
    """Bounds, rate limits, nominal point and linear model of a spec, as arrays.

    ``u_min``, ``u_max``, ``du_max`` follow the platform's ``constraints`` updates through
    :meth:`apply`.
    """

    dt: float
    u_min: np.ndarray
    u_max: np.ndarray
    du_max: np.ndarray
    y_min: np.ndarray
    y_max: np.ndarray
    x0: np.ndarray
    u0: np.ndarray
    d0: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    W_e: np.ndarray

    @classmethod
    def of(cls, spec: PlantSpec) -> SpecArrays:
        lin = spec.linear
        return cls(
            dt=spec.dt,
            u_min=np.array([s.min for s in spec.inputs]),
            u_max=np.array([s.max for s in spec.inputs]),
            du_max=np.array(spec.rate_limits),
            y_min=np.array([s.min for s in spec.outputs]),
            y_max=np.array([s.max for s in spec.outputs]),
            x0=np.array(lin.x0), u0=np.array(lin.u0), d0=np.array(lin.d0),
            A=np.array(lin.A), B=np.array(lin.B), C=np.array(lin.C),
            W_e=np.array(spec.weights.W_e),
        )

    def apply(self, update: ConstraintsUpdate) -> None:
        n_u = len(self.u_min)
        for name in ("u_min", "u_max", "du_max"):
            v = np.array(getattr(update, name), dtype=float)
            if v.shape != (n_u,):
                raise ValueError(f"constraints: {name} needs {n_u} values")
            setattr(self, name, v)


def parameter(spec: PlantSpec, name: str) -> float:
    """The value of the plant parameter ``name``."""
    for p in spec.parameters:
        if p.name == name:
            return p.value
    raise ValueError(f"plant {spec.plant!r} has no parameter {name!r}")


def index_of(signals: tuple[SignalSpec, ...], name: str) -> int:
    """Position of the signal ``name`` in a spec's signal list."""
    for i, s in enumerate(signals):
        if s.name == name:
            return i
    raise ValueError(f"no signal {name!r}; the spec has {', '.join(s.name for s in signals)}")
