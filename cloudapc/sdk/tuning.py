"""Tuning that does not depend on the units the plant spec arrives in.

A constant with units means something else when the units change: an MPC move weight of
``0.5e-7`` per (m3/h)^2 or a Kalman covariance of ``1e-5`` (t/m3)^2 retunes the controller when a
site hands its spec over in scaled units (``docs/scaling.md``). Here each such number is stated in
the units it was tuned in, named by the range (``max - min``) every signal has in those units, and
converted with the ranges of the spec at hand: a weight on a squared signal is divided by the
square of ``spec range / reference range``, a variance multiplied by it. In the reference units
the factors are exactly one, so the numbers are the ones written.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cloudapc.protocol import PlantSpec, SignalSpec
from cloudapc.sdk.mpc import MPCSettings


def _ranges(signals: tuple[SignalSpec, ...]) -> tuple[float, ...]:
    return tuple(s.max - s.min for s in signals)


@dataclass(frozen=True, slots=True)
class Ranges:
    """``max - min`` of each output and input in the units a tuning was made in."""

    outputs: tuple[float, ...]
    inputs: tuple[float, ...]

    @classmethod
    def of(cls, spec: PlantSpec) -> Ranges:
        """The spec's own ranges (on a scaled spec, all ones)."""
        return cls(_ranges(spec.outputs), _ranges(spec.inputs))

    def factors(self, spec: PlantSpec) -> tuple[np.ndarray, np.ndarray]:
        """``(f_y (n_y,), f_u (n_u,))``: the spec's units in one reference unit of each output
        and input, ``spec range / reference range``."""
        mine = Ranges.of(spec)
        if len(mine.outputs) != len(self.outputs) or len(mine.inputs) != len(self.inputs):
            raise ValueError(f"the tuning's reference ranges are for {len(self.outputs)} outputs "
                             f"and {len(self.inputs)} inputs; plant {spec.plant!r} has "
                             f"{len(mine.outputs)} and {len(mine.inputs)}")
        f_y = np.array(mine.outputs) / np.array(self.outputs)
        f_u = np.array(mine.inputs) / np.array(self.inputs)
        if not (np.all(np.isfinite(f_y)) and np.all(f_y > 0) and np.all(np.isfinite(f_u))
                and np.all(f_u > 0)):
            raise ValueError(f"plant {spec.plant!r}: every signal needs a finite, positive range "
                             f"for a tuning in reference units")
        return f_y, f_u


@dataclass(frozen=True, slots=True)
class MPCTuning:
    """An :class:`~cloudapc.sdk.ObserverMPC`'s horizons, weights and observer covariances in
    the units of ``ranges`` (None: units in which every range is one, as a scaled spec's are).

    ``Q`` and ``Psi`` weigh squared output errors and slacks, ``R`` squared moves (the diagonals of
    the seed's eq. MPC problem); ``Q_w`` is the variance of each input-disturbance state's step,
    ``R_n`` of each measurement (eqs. ss_aug to observer2). :meth:`settings` and
    :meth:`covariances` give them in the units of a spec.
    """

    N_p: int
    N_c: int
    N_b: int
    Q: tuple[float, ...]
    R: tuple[float, ...]
    Psi: tuple[float, ...]
    Q_w: tuple[float, ...]
    R_n: tuple[float, ...]
    ranges: Ranges | None = None
    eps: float = 1e-6
    max_iter: int = 4000

    def _factors(self, spec: PlantSpec) -> tuple[np.ndarray, np.ndarray]:
        n_y, n_u = len(spec.outputs), len(spec.inputs)
        for name, v, n, what in (("Q", self.Q, n_y, "output"), ("R", self.R, n_u, "input"),
                                 ("Psi", self.Psi, n_y, "output"),
                                 ("Q_w", self.Q_w, n_u, "input"), ("R_n", self.R_n, n_y, "output")):
            if len(v) != n:
                raise ValueError(f"MPCTuning.{name} needs one value per {what} of plant "
                                 f"{spec.plant!r} ({n}), got {len(v)}")
        ref = self.ranges or Ranges((1.0,) * n_y, (1.0,) * n_u)
        return ref.factors(spec)

    def settings(self, spec: PlantSpec) -> MPCSettings:
        """The QP's weights in the units of ``spec``."""
        f_y, f_u = self._factors(spec)
        return MPCSettings(
            N_p=self.N_p, N_c=self.N_c, N_b=self.N_b,
            Q=tuple((np.asarray(self.Q) / f_y ** 2).tolist()),
            R=tuple((np.asarray(self.R) / f_u ** 2).tolist()),
            Psi=tuple((np.asarray(self.Psi) / f_y ** 2).tolist()),
            eps=self.eps, max_iter=self.max_iter)

    def covariances(self, spec: PlantSpec) -> tuple[np.ndarray, np.ndarray]:
        """``(Q_w (n_u, n_u), R_n (n_y, n_y))``, diagonal, in the units of ``spec``."""
        f_y, f_u = self._factors(spec)
        return np.diag(np.asarray(self.Q_w) * f_u ** 2), np.diag(np.asarray(self.R_n) * f_y ** 2)


__all__ = ["MPCTuning", "Ranges"]
