"""The seed's input/output controllability analysis (appendix "Surge Tank Model Input/Output
Controllability Analysis"), for any embedded plant, from its linearisation at the nominal point.

Five steps, as in the appendix: state controllability and observability, poles and invariant
zeros, the relative gain array, singular values of the scaled plant and disturbance models
against frequency, and ``G~^-1 G~_d`` (perfect disturbance rejection within the input bounds).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.optimize

from cloudapc.analysis.numerics import (
    Residue,
    controllability_matrix,
    frequency_response,
    invariant_zeros,
    modes,
    observability_matrix,
    residues,
    rga,
    transfer_strings,
)
from cloudapc.model import LinearModel, PlantModel, Signal

ScalingRule = Literal["directional", "literal"]
SCALING_RULES: tuple[ScalingRule, ...] = ("directional", "literal")

#: two G(jw) that differ by less than this (relative) count as the same: "constant over w"
_CONSTANT_RTOL = 1e-6


@dataclass(frozen=True, slots=True)
class Scaling:
    """Diagonals of ``D_y (n_y,)``, ``D_u (n_u,)``, ``D_d (n_d,)`` (eq. scaling), deviation form.

    ``D_y``: the smaller distance from nominal to a bound (the output may move that far either
    way). ``D_d``: the larger (the worst excursion). ``D_u`` under the ``directional`` rule: the
    room each input has in the direction that rejecting the disturbances at their worst needs
    (``input_direction`` +1 up, -1 down, 0 unused: then the smaller room); under ``literal``:
    the smaller room, the seed's words read literally.
    """

    rule: ScalingRule
    D_y: np.ndarray
    D_u: np.ndarray
    D_d: np.ndarray
    input_direction: np.ndarray
    #: sign of each disturbance's worst excursion: +1 up to its maximum, -1 down to its minimum
    disturbance_direction: np.ndarray


@dataclass(frozen=True, slots=True)
class SingularValues:
    """Singular values at one frequency ``omega`` (rad per time unit), largest first."""

    omega: float
    plant: np.ndarray
    disturbance: np.ndarray


@dataclass(frozen=True, slots=True)
class StateStructure:
    """Step one: state controllability and observability, by the ranks of their matrices."""

    controllability: np.ndarray  # (n_x, n_x n_u)
    controllability_rank: int
    observability: np.ndarray  # (n_y n_x, n_x)
    observability_rank: int

    @property
    def controllable(self) -> bool:
        return self.controllability_rank == self.controllability.shape[0]

    @property
    def observable(self) -> bool:
        return self.observability_rank == self.observability.shape[1]


@dataclass(frozen=True, slots=True)
class PolesZeros:
    """Step two: the poles with their right eigenvectors, and the finite invariant zeros."""

    poles: np.ndarray  # (n_x,) complex, slowest first
    eigenvectors: np.ndarray  # (n_x, n_x) complex, one column per pole
    zeros: np.ndarray  # (n_z,) complex, finite invariant zeros


@dataclass(frozen=True, slots=True)
class RelativeGains:
    """Step three: the relative gain array at both ends of the frequency grid, and how much it
    varies over it."""

    low: np.ndarray  # (n_y, n_u) complex, at omega[0]
    high: np.ndarray  # (n_y, n_u) complex, at omega[-1]
    constant: bool
    max_imag: float  # the largest imaginary part of an RGA element over omega


@dataclass(frozen=True, slots=True)
class ScaledModels:
    """Step four: the scaled plant ``G~`` and disturbance model ``G~_d``, as partial fractions
    and by their singular values on the frequency grid."""

    plant: list[Residue] | None  # partial fractions of G~; None: A not diagonalisable
    disturbance: list[Residue] | None
    sigma_plant: np.ndarray  # (n_w, min(n_y, n_u)) singular values of G~(jw), largest first
    sigma_disturbance: np.ndarray  # (n_w, min(n_y, n_d)) singular values of G~_d(jw)
    #: the highest frequency below which sigma_max(G~_d) >= 1 (control needed); None if never
    disturbance_crossover: float | None


@dataclass(frozen=True, slots=True)
class Rejection:
    """Step five: ``G~^-1 G~_d``, the input moves that reject the disturbances perfectly."""

    ginv_gd_low: np.ndarray  # (n_u, n_d) complex: G~^-1 G~_d at omega[0]
    ginv_gd_max: np.ndarray  # (n_u, n_d): max over omega of |G~^-1 G~_d|
    ginv_gd_constant: bool

    @property
    def perfect(self) -> bool:
        """Skogestad's test: every ``|G~^-1 G~_d|`` element below 1 at every frequency."""
        return bool(np.all(self.ginv_gd_max < 1.0))


@dataclass(frozen=True)
class Analysis:
    """All figures of the analysis for one plant, one part per step of the appendix.

    ``G~ = D_y^-1 G D_u`` and ``G~_d = D_y^-1 G_d D_d`` are the scaled plant and disturbance
    models; ``omega`` is the frequency grid of the singular-value figure.
    """

    plant: PlantModel
    linear: LinearModel
    omega: np.ndarray  # (n_w,) rad per time unit
    scaling: Scaling
    structure: StateStructure
    modes: PolesZeros
    rga: RelativeGains
    scaled: ScaledModels
    rejection: Rejection

    def scaled_plant_strings(self) -> list[list[str]] | None:
        """``G~`` written out element by element (``85.71/s`` ...)."""
        if self.scaled.plant is None:
            return None
        return transfer_strings(self.scaled.plant, self._scaled_d())

    def scaled_disturbance_strings(self) -> list[list[str]] | None:
        if self.scaled.disturbance is None:
            return None
        return transfer_strings(self.scaled.disturbance,
                                np.zeros((self.plant.n_y, self.plant.n_d)))

    def _scaled_d(self) -> np.ndarray:
        s = self.scaling
        return np.diag(1.0 / s.D_y) @ self.linear.D @ np.diag(s.D_u)

    def singular_values_at(self, omegas: list[float]) -> list[SingularValues]:
        """The singular values of ``G~`` and ``G~_d`` at the given frequencies."""
        w = np.asarray(omegas, dtype=float)
        Gp, Gd = self.scaled_response(w)
        return [SingularValues(omega=float(wk), plant=np.linalg.svd(Gp[k], compute_uv=False),
                               disturbance=np.linalg.svd(Gd[k], compute_uv=False))
                for k, wk in enumerate(w)]

    def scaled_response(self, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``G~(jw) (n_w, n_y, n_u)`` and ``G~_d(jw) (n_w, n_y, n_d)`` on ``omega``."""
        return _scaled_response(self.linear, self.scaling, omega)

    def sample_frequencies(self) -> list[float]:
        """Each decade of the grid, and the disturbance crossover: the points the CLI prints."""
        lo, hi = math.log10(self.omega[0]), math.log10(self.omega[-1])
        points = [10.0 ** k for k in range(math.ceil(lo - 1e-9), math.floor(hi + 1e-9) + 1)]
        crossover = self.scaled.disturbance_crossover
        if crossover is not None:
            points.append(crossover)
        return sorted(points)


def analyze(plant: PlantModel, rule: ScalingRule = "directional") -> Analysis:
    """Run the appendix's analysis on ``plant`` linearised at its nominal point."""
    if rule not in SCALING_RULES:
        raise ValueError(f"unknown scaling rule {rule!r}; use one of {', '.join(SCALING_RULES)}")
    lin = plant.linearise()
    A, B, C, D = lin.A, lin.B, lin.C, lin.D
    ctrb, obsv = controllability_matrix(A, B), observability_matrix(A, C)
    poles, vectors = modes(A)
    zeros = invariant_zeros(A, B, C, D)
    omega = frequency_grid(poles, zeros)

    G = frequency_response(A, B, C, D, omega)
    lam = rga(G)
    scaling = scaling_matrices(plant, lin, omega[0], rule)
    Gp, Gd = _scaled_response(lin, scaling, omega)
    ginv_gd = np.linalg.pinv(Gp) @ Gd
    sigma_p = np.linalg.svd(Gp, compute_uv=False)
    sigma_d = (np.linalg.svd(Gd, compute_uv=False) if plant.n_d
               else np.zeros((len(omega), 0)))
    Du, Dy_inv, Dd = np.diag(scaling.D_u), np.diag(1.0 / scaling.D_y), np.diag(scaling.D_d)
    plant_terms = residues(A, B, C)
    dist_terms = residues(A, lin.G_d, C)
    return Analysis(
        plant=plant, linear=lin, omega=omega, scaling=scaling,
        structure=StateStructure(
            controllability=ctrb, controllability_rank=int(np.linalg.matrix_rank(ctrb)),
            observability=obsv, observability_rank=int(np.linalg.matrix_rank(obsv))),
        modes=PolesZeros(poles=poles, eigenvectors=vectors, zeros=zeros),
        rga=RelativeGains(low=lam[0], high=lam[-1], constant=_constant(lam),
                          max_imag=float(np.max(np.abs(lam.imag), initial=0.0))),
        scaled=ScaledModels(
            plant=None if plant_terms is None else
            [Residue(t.pole, Dy_inv @ t.R @ Du) for t in plant_terms],
            disturbance=None if dist_terms is None else
            [Residue(t.pole, Dy_inv @ t.R @ Dd) for t in dist_terms],
            sigma_plant=sigma_p, sigma_disturbance=sigma_d,
            disturbance_crossover=_crossover(lin, scaling, omega, sigma_d)),
        rejection=Rejection(ginv_gd_low=ginv_gd[0], ginv_gd_max=np.max(np.abs(ginv_gd), axis=0),
                            ginv_gd_constant=_constant(ginv_gd)),
    )


def frequency_grid(poles: np.ndarray, zeros: np.ndarray, n: int = 600) -> np.ndarray:
    """Log-spaced, from three decades below the slowest nonzero pole or zero to two above the
    fastest (0.01 to 1e4 rad/h for the surge tank); 1 rad per time unit if there are none."""
    mags = [abs(complex(v)) for v in np.concatenate([poles, zeros]) if abs(complex(v)) > 1e-9]
    lo, hi = (min(mags), max(mags)) if mags else (1.0, 1.0)
    return np.logspace(math.floor(math.log10(lo)) - 3, math.ceil(math.log10(hi)) + 2, n)


def scaling_matrices(plant: PlantModel, lin: LinearModel, omega_low: float,
                     rule: ScalingRule = "directional") -> Scaling:
    """The scaling of eq. scaling from the plant's bounds (seed Table tab: tank par).

    The input directions come from ``G^-1 G_d e`` at ``omega_low`` (pseudo-inverse when not
    square), ``e`` each disturbance's worst excursion with its sign, summed over disturbances:
    the input moves that hold the outputs still against all of them.
    """
    def room(s: Signal) -> tuple[float, float]:
        return s.hi - s.nominal, s.nominal - s.lo  # up, down

    D_y = np.array([min(room(s)) for s in plant.outputs])
    D_d = np.array([max(room(s)) for s in plant.disturbances])
    d_dir = np.array([1.0 if room(s)[0] >= room(s)[1] else -1.0 for s in plant.disturbances])
    for s, v in zip(plant.outputs, D_y, strict=True):
        if not v > 0:
            raise ValueError(f"plant {plant.name!r}: output {s.name!r} has its nominal "
                             f"{s.nominal} on a bound; scaling needs room on both sides")
    direction = np.zeros(plant.n_u)
    if rule == "directional" and plant.n_d:
        G = frequency_response(lin.A, lin.B, lin.C, lin.D, np.array([omega_low]))[0]
        Gd = frequency_response(lin.A, lin.G_d, lin.C, np.zeros((plant.n_y, plant.n_d)),
                                np.array([omega_low]))[0]
        need = (np.linalg.pinv(G) @ Gd @ (D_d * d_dir)).real
        direction = np.where(np.abs(need) > 1e-12 * max(1.0, float(np.max(np.abs(need)))),
                             np.sign(need), 0.0)
    D_u = np.array([room(s)[0] if k > 0 else room(s)[1] if k < 0 else min(room(s))
                    for s, k in zip(plant.inputs, direction, strict=True)])
    for s, v in zip(plant.inputs, D_u, strict=True):
        if not v > 0:
            raise ValueError(f"plant {plant.name!r}: input {s.name!r} has no room from its "
                             f"nominal {s.nominal} in the direction scaling needs")
    return Scaling(rule=rule, D_y=D_y, D_u=D_u, D_d=D_d, input_direction=direction,
                   disturbance_direction=d_dir)


def _scaled_response(lin: LinearModel, s: Scaling,
                     omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``G~(jw)`` and ``G~_d(jw)`` on ``omega``: shapes ``(n_w, n_y, n_u)``, ``(n_w, n_y, n_d)``."""
    n_y, n_d = lin.C.shape[0], lin.G_d.shape[1]
    G = frequency_response(lin.A, lin.B, lin.C, lin.D, omega)
    Gd = frequency_response(lin.A, lin.G_d, lin.C, np.zeros((n_y, n_d)), omega)
    Dy_inv = np.diag(1.0 / s.D_y)
    return Dy_inv @ G @ np.diag(s.D_u), Dy_inv @ Gd @ np.diag(s.D_d)


def _constant(stack: np.ndarray) -> bool:
    """True when every matrix of ``stack (n_w, ...)`` equals the first, to ``_CONSTANT_RTOL``."""
    scale = max(1.0, float(np.max(np.abs(stack[0])))) if stack[0].size else 1.0
    return bool(np.max(np.abs(stack - stack[0]), initial=0.0) <= _CONSTANT_RTOL * scale)


def _crossover(lin: LinearModel, s: Scaling, omega: np.ndarray,
               sigma_d: np.ndarray) -> float | None:
    """The highest frequency where ``sigma_max(G~_d)`` falls through 1, refined by root finding
    between grid points (``sqrt(300^2 - 75^2)`` = 290.5 rad/h for the surge tank)."""
    if sigma_d.shape[1] == 0:
        return None
    above = sigma_d[:, 0] >= 1.0
    if not above.any() or above[-1]:
        return None  # never needed, or still needed at the top of the grid
    k = int(np.nonzero(above)[0][-1])

    def excess(log_w: float) -> float:
        Gd = _scaled_response(lin, s, np.array([10.0 ** log_w]))[1][0]
        return float(np.linalg.svd(Gd, compute_uv=False)[0]) - 1.0

    root = scipy.optimize.brentq(excess, math.log10(omega[k]), math.log10(omega[k + 1]),
                                 xtol=1e-12)
    return float(10.0 ** root)
