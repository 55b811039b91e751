"""The analysis as JSON (``cloudapc-market analyze --json``): a pydantic model at the boundary."""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict

from cloudapc.analysis.controllability import Analysis, ScalingRule
from cloudapc.model import Signal


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class ComplexValue(_Frozen):
    """A complex number: a pole, a zero, an eigenvector entry."""

    re: float
    im: float


class SignalScaling(_Frozen):
    """One signal's scaling factor (deviation units per scaled unit) and where it comes from."""

    name: str
    unit: str
    nominal: float
    lo: float
    hi: float
    factor: float
    #: "up" / "down": the room toward the upper / lower bound; "both": the smaller of the two
    #: (outputs, unused inputs); "worst": the larger (disturbances)
    side: str


class ScalingReport(_Frozen):
    rule: ScalingRule
    outputs: list[SignalScaling]
    inputs: list[SignalScaling]
    disturbances: list[SignalScaling]


class Residue(_Frozen):
    """A partial-fraction term ``R / (s - pole)`` of a scaled transfer-function matrix."""

    pole: ComplexValue
    R: list[list[float]]


class SingularValuePoint(_Frozen):
    omega: float
    plant: list[float]
    disturbance: list[float]


class AnalysisReport(_Frozen):
    """Every figure ``analyze`` prints. Frequencies in rad per ``time_unit``; matrices as lists
    of rows; rows of RGA and transfer matrices are outputs, columns inputs (or disturbances)."""

    plant: str
    title: str
    time_unit: str
    states: list[str]
    inputs: list[str]
    outputs: list[str]
    disturbances: list[str]
    A: list[list[float]]
    B: list[list[float]]
    G_d: list[list[float]]
    C: list[list[float]]
    D: list[list[float]]
    controllability_matrix: list[list[float]]
    controllability_rank: int
    controllable: bool
    observability_matrix: list[list[float]]
    observability_rank: int
    observable: bool
    poles: list[ComplexValue]
    #: one right eigenvector per pole, in the poles' order
    eigenvectors: list[list[ComplexValue]]
    #: finite invariant (multivariable) zeros
    zeros: list[ComplexValue]
    #: real part of the RGA at ``rga_frequencies[0]``
    rga: list[list[float]]
    rga_high: list[list[float]]
    rga_frequencies: list[float]
    rga_max_imag: float
    rga_constant: bool
    scaling: ScalingReport
    scaled_plant: list[list[str]] | None
    scaled_disturbance: list[list[str]] | None
    scaled_plant_residues: list[Residue] | None
    scaled_disturbance_residues: list[Residue] | None
    #: |G~^-1 G~_d| at ``ginv_gd_frequency`` (rows inputs, columns disturbances): what
    #: Skogestad's criterion (every element < 1) is about
    ginv_gd: list[list[float]]
    #: its real part, with signs: + means the input moves up to reject the disturbance
    ginv_gd_signed: list[list[float]]
    ginv_gd_max: list[list[float]]
    ginv_gd_frequency: float
    ginv_gd_constant: bool
    perfect_rejection: bool
    #: sigma_max(G~_d) >= 1 below this frequency: control is needed there
    disturbance_crossover: float | None
    #: sigma_min(G~) at the lowest frequency of the grid
    plant_sigma_min_low: float
    frequency_range: list[float]
    singular_values: list[SingularValuePoint]


def _r(v: float) -> float:
    """Twelve significant digits, and no ``-0``: the round-off of the linearisation dropped."""
    return float(f"{float(v):.12g}") + 0.0


def _c(z: complex) -> ComplexValue:
    return ComplexValue(re=_r(z.real), im=_r(z.imag))


def _m(a: np.ndarray) -> list[list[float]]:
    return [[_r(v) for v in row] for row in np.real(a)]


def _residues(a: Analysis, which: str) -> list[Residue] | None:
    terms = a.scaled.plant if which == "plant" else a.scaled.disturbance
    if terms is None:
        return None
    return [Residue(pole=_c(t.pole), R=_m(t.R)) for t in terms]


def to_report(a: Analysis) -> AnalysisReport:
    """The JSON view of an analysis."""
    p, lin, s = a.plant, a.linear, a.scaling
    st, pz, lam, sm, rj = a.structure, a.modes, a.rga, a.scaled, a.rejection

    def side(k: float) -> str:
        return "up" if k > 0 else "down" if k < 0 else "both"

    def scaled(signals: tuple[Signal, ...], factors: np.ndarray,
               sides: list[str]) -> list[SignalScaling]:
        return [SignalScaling(name=sig.name, unit=sig.unit, nominal=sig.nominal, lo=sig.lo,
                              hi=sig.hi, factor=_r(f), side=sd)
                for sig, f, sd in zip(signals, factors, sides, strict=True)]

    return AnalysisReport(
        plant=p.name, title=p.title, time_unit=p.time_unit,
        states=[x.name for x in p.states], inputs=[x.name for x in p.inputs],
        outputs=[x.name for x in p.outputs], disturbances=[x.name for x in p.disturbances],
        A=_m(lin.A), B=_m(lin.B), G_d=_m(lin.G_d), C=_m(lin.C), D=_m(lin.D),
        controllability_matrix=_m(st.controllability),
        controllability_rank=st.controllability_rank, controllable=st.controllable,
        observability_matrix=_m(st.observability), observability_rank=st.observability_rank,
        observable=st.observable,
        poles=[_c(z) for z in pz.poles],
        eigenvectors=[[_c(z) for z in pz.eigenvectors[:, k]] for k in range(len(pz.poles))],
        zeros=[_c(z) for z in pz.zeros],
        rga=_m(lam.low), rga_high=_m(lam.high),
        rga_frequencies=[float(a.omega[0]), float(a.omega[-1])],
        rga_max_imag=lam.max_imag,
        rga_constant=lam.constant,
        scaling=ScalingReport(
            rule=s.rule,
            outputs=scaled(p.outputs, s.D_y, ["both"] * p.n_y),
            inputs=scaled(p.inputs, s.D_u, [side(k) for k in s.input_direction]),
            disturbances=scaled(p.disturbances, s.D_d, ["worst"] * p.n_d)),
        scaled_plant=a.scaled_plant_strings(),
        scaled_disturbance=a.scaled_disturbance_strings(),
        scaled_plant_residues=_residues(a, "plant"),
        scaled_disturbance_residues=_residues(a, "disturbance"),
        ginv_gd=_m(np.abs(rj.ginv_gd_low)),
        ginv_gd_signed=_m(rj.ginv_gd_low),
        ginv_gd_max=_m(rj.ginv_gd_max),
        ginv_gd_frequency=float(a.omega[0]), ginv_gd_constant=rj.ginv_gd_constant,
        perfect_rejection=rj.perfect,
        disturbance_crossover=(None if sm.disturbance_crossover is None
                               else _r(sm.disturbance_crossover)),
        plant_sigma_min_low=_r(sm.sigma_plant[0, -1]) if sm.sigma_plant.size else 0.0,
        frequency_range=[float(a.omega[0]), float(a.omega[-1])],
        singular_values=[SingularValuePoint(omega=_r(v.omega), plant=[_r(x) for x in v.plant],
                                            disturbance=[_r(x) for x in v.disturbance])
                         for v in a.singular_values_at(a.sample_frequencies())],
    )
