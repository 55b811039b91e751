"""A complete protocol controller around :class:`CondensedMPC`, with the seed's two observers.

For the bumpless transfer of section 3.3, one Kalman observer follows the real plant (its
measurement and the input actually applied) and another the vendor's shadow loop. Each loop has
its own QP, so warm starts never mix. When control passes to this controller, the real observer
is already in step with the plant and the move is measured from the applied input, so the first
real move continues from ``u(k-1)``.
"""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from cloudapc.protocol import ConstraintsUpdate, Controller, Observation, PlantSpec
from cloudapc.sdk.discrete import discretise
from cloudapc.sdk.mpc import CondensedMPC, MPCSettings
from cloudapc.sdk.observer import KalmanObserver
from cloudapc.sdk.tuning import MPCTuning
from cloudapc.sdk.vectors import SpecArrays


@dataclass
class MPCLoop:
    """One closed loop's estimator, QP and last move plan."""

    observer: KalmanObserver
    mpc: CondensedMPC
    plan: np.ndarray


class ObserverMPC(Controller):
    """Subclasses set ``tuning`` (or ``settings``, ``Q_w`` and ``R_n``) and give :meth:`predict`.

    ``tuning`` states the weights and covariances in the units of its reference ranges, and they
    are converted to the units of the spec at ``init`` (:mod:`cloudapc.sdk.tuning`): the same
    controller whatever units the spec comes in, scaled ones included (docs/scaling.md). Without
    it, ``settings`` and ``Q_w``, ``R_n`` are taken in the spec's units as they stand, which
    retunes the controller when those units change.
    """

    tuning: ClassVar[MPCTuning | None] = None
    settings: MPCSettings
    Q_w: ClassVar[float] = 1.0     # process-noise covariance of the disturbance states, x I
    R_n: ClassVar[float] = 1e-5    # measurement-noise covariance, x I

    def init(self, spec: PlantSpec) -> None:
        self.spec = spec
        self.arr = arr = SpecArrays.of(spec)
        self.Phi, self.Gamma = discretise(arr.A, arr.B, arr.dt)
        self.y0 = arr.C @ arr.x0
        n_u, n_y = len(arr.u0), len(self.y0)
        if self.tuning is not None:
            self.settings = self.tuning.settings(spec)
            Q_w, R_n = self.tuning.covariances(spec)
        else:
            Q_w, R_n = self.Q_w * np.eye(n_u), self.R_n * np.eye(n_y)
        self.setup(spec)
        G0 = self.initial_sensitivity()
        self.loops = {
            which: MPCLoop(
                observer=KalmanObserver(self.Phi, self.Gamma, arr.C, Q_w, R_n, arr.x0, arr.u0,
                                        predict=self.observer_model()),
                mpc=CondensedMPC(self.settings, arr.u_min, arr.u_max, arr.du_max, arr.y_min,
                                 arr.y_max, G0),
                plan=np.zeros(n_u * self.settings.N_c),
            )
            for which in ("real", "shadow")
        }

    def setup(self, spec: PlantSpec) -> None:  # noqa: B027 - optional hook
        """Build prediction models once, before the loops are made."""

    def observer_model(self):  # type: ignore[no-untyped-def]
        """A prediction model for the observer, or None for the linear one (eq. observer2)."""
        return None

    @abstractmethod
    def initial_sensitivity(self) -> np.ndarray:
        """``G (n_y N_p, n_u N_c)`` to build the QP with."""

    @abstractmethod
    def predict(
        self, loop: MPCLoop, x: np.ndarray, v: np.ndarray, u_prev: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """``(y_free, G)`` with predictions ``Y = y_free + G dU``; ``G`` None if unchanged."""

    def _move(self, which: str, obs: Observation) -> Sequence[float]:
        loop = self.loops[which]
        u_prev = np.asarray(obs.u_prev, dtype=float)
        loop.observer.update(np.asarray(obs.y, dtype=float), u_prev)
        y_free, G = self.predict(loop, loop.observer.x, loop.observer.v, u_prev)
        if G is not None:
            loop.mpc.update_model(G)
        sol = loop.mpc.solve(y_free, np.asarray(obs.r, dtype=float), u_prev)
        loop.plan = sol.dU
        return sol.u.tolist()

    def shadow_step(self, obs: Observation) -> Sequence[float]:
        return self._move("shadow", obs)

    def step(self, obs: Observation) -> Sequence[float]:
        return self._move("real", obs)

    def observe(self, obs: Observation) -> None:
        self.loops["real"].observer.update(np.asarray(obs.y, float), np.asarray(obs.u_prev, float))

    def constraints(self, update: ConstraintsUpdate) -> None:
        self.arr.apply(update)
        for loop in self.loops.values():
            loop.mpc.set_limits(self.arr.u_min, self.arr.u_max, self.arr.du_max)
