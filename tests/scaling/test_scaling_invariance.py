"""The reference vendors are the same controllers in scaled units, and so is the whole run.

Tolerances: outputs to 1e-6 of their units, inputs to 1e-3 m3/h, SSE and scores to 1e-6
relative. The scaled problem is the physical one up to rounding (every tuning number transforms
with its signal), so OSQP normally takes the same iterations and the runs agree to rounding:
measured 5e-14 m3 on the level and 6e-12 m3/h on the moves. Should a rounding difference end
one solve an iteration earlier, a move may differ by OSQP's tolerance, 1e-6 of a rate limit
(1e-4 m3/h): the bounds are those of tests/runtime/test_runtime_golden.py, ten times that.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from cloudapc_vendor_inverse import ModifiedInverse
from cloudapc_vendor_lmpc import TUNING, LinearMPC
from cloudapc_vendor_nmpc import NonlinearMPC

from cloudapc.market.scaling import VendorScaling
from cloudapc.model import SURGE_TANK, rk4_step
from cloudapc.protocol import ConstraintsUpdate, Controller, Observation
from cloudapc.runtime import Competition, Hosting, compete
from cloudapc.sdk import MPCSettings, balancing_input

Y_TOL, U_TOL, REL = 1e-6, 1e-3, 1e-6
VENDORS: dict[str, type[Controller]] = {
    "inverse": ModifiedInverse, "lmpc": LinearMPC, "nmpc": NonlinearMPC}


def _S(scaling: VendorScaling) -> tuple[np.ndarray, np.ndarray]:
    return np.array(scaling.y.span), np.array(scaling.u.span)


def test_mpc_tuning_is_exactly_the_seed_in_physical_units(physical) -> None:
    assert TUNING.settings(physical) == MPCSettings(
        N_p=30, N_c=5, N_b=6, Q=(1e-3, 1.0), R=(0.5e-7, 0.5e-7), Psi=(1e7, 1e7))
    Q_w, R_n = TUNING.covariances(physical)
    np.testing.assert_array_equal(Q_w, 30.0 * np.eye(2))
    np.testing.assert_array_equal(R_n, 1e-5 * np.eye(2))


def test_mpc_tuning_transforms_with_its_signals(scaling) -> None:
    S_y, S_u = _S(scaling)
    s = TUNING.settings(scaling.spec)
    np.testing.assert_allclose(s.Q, np.array([1e-3, 1.0]) * S_y ** 2, rtol=1e-15)
    np.testing.assert_allclose(s.Q, scaling.spec.weights.W_e, rtol=1e-15)  # still Q = W_e
    np.testing.assert_allclose(s.R, 0.5e-7 * S_u ** 2, rtol=1e-15)
    np.testing.assert_allclose(s.Psi, 1e7 * S_y ** 2, rtol=1e-15)
    Q_w, R_n = TUNING.covariances(scaling.spec)
    np.testing.assert_allclose(np.diag(Q_w), 30.0 / S_u ** 2, rtol=1e-15)
    np.testing.assert_allclose(np.diag(R_n), 1e-5 / S_y ** 2, rtol=1e-15)


@pytest.mark.parametrize("cls", [LinearMPC, NonlinearMPC])
def test_the_observer_is_the_same_observer(cls, physical, scaling) -> None:  # type: ignore[no-untyped-def]
    """``L~ = T^-1 L S_y`` with ``T = diag(S_x, S_u)``: the same estimates in scaled units."""
    p, s = cls(), cls()
    p.init(physical)
    s.init(scaling.spec)
    S_y, S_u = _S(scaling)
    T = np.concatenate([np.array(scaling.x.span), S_u])
    L, L_s = p.loops["real"].observer.L, s.loops["real"].observer.L
    np.testing.assert_allclose(L_s, L / T[:, None] * S_y[None, :], rtol=1e-8, atol=1e-12)


def test_the_inverse_law_is_the_same_law(physical, scaling) -> None:
    _, _, C, D = ModifiedInverse().design(physical)
    _, _, C_s, D_s = ModifiedInverse().design(scaling.spec)
    S_y, S_u = _S(scaling)
    np.testing.assert_allclose(D_s, D / S_u[:, None] * S_y[None, :], rtol=1e-12)
    np.testing.assert_allclose(C_s, C / S_u[:, None] * S_y[None, :], rtol=1e-12)
    assert balancing_input(physical, 0, 1, 0) == 750.0          # the seed's clamp: q_o
    cap = scaling.move([balancing_input(scaling.spec, 0, 1, 0), 0.0])[0]
    assert cap == pytest.approx(750.0, rel=1e-14)


def _loop(controller: Controller, scaling: VendorScaling | None, n: int = 250
          ) -> tuple[np.ndarray, np.ndarray]:
    """``n`` samples of ``step`` on the mismatched plant: the feed density steps below the
    density set-point (the water shuts, the inverse controller's clamp acts), the level
    set-point moves, and at sample 150 the limits tighten. Physical ``y``, ``u``."""
    plant = SURGE_TANK.with_input_gains([1.0, 1.1])
    out: Callable[[Observation], Observation] = (
        (lambda o: o) if scaling is None else scaling.observation)
    x, u = [10.0, 1.4], [600.0, 150.0]
    ys, us = [], []
    for k in range(n):
        if k == 150:
            update = ConstraintsUpdate(u_min=(300.0, 0.0), u_max=(1000.0, 600.0),
                                       du_max=(60.0, 100.0))
            controller.constraints(update if scaling is None else scaling.constraints(update))
        r = (10.0, 1.4) if k < 100 else (11.0, 1.38)
        obs = Observation(k=k, t=k * SURGE_TANK.dt, y=tuple(x), r=r, u_prev=tuple(u))
        move = [float(v) for v in controller.step(out(obs))]
        u = move if scaling is None else scaling.move(move)
        x = rk4_step(plant, x, u, [1.5 if k < 10 else 1.33], SURGE_TANK.dt)
        ys.append(x)
        us.append(u)
    return np.array(ys), np.array(us)


@pytest.mark.parametrize("name", list(VENDORS))
def test_each_vendor_alone_moves_the_same(name, physical, scaling) -> None:  # type: ignore[no-untyped-def]
    cls = VENDORS[name]
    p, s = cls(), cls()
    p.init(physical)
    s.init(scaling.spec)
    y, u = _loop(p, None)
    y_s, u_s = _loop(s, scaling)
    assert np.abs(np.diff(u, axis=0)).max() > 50.0              # the loop really moved
    if name == "inverse":
        assert np.any(u[:, 0] == 750.0) and np.any(u[:, 1] == 0.0)  # the clamp acted
    np.testing.assert_allclose(y_s, y, rtol=0, atol=Y_TOL)
    np.testing.assert_allclose(u_s, u, rtol=0, atol=U_TOL)


# -- the platform, sandboxed ----------------------------------------------------------------
@pytest.fixture(scope="module")
def both(short) -> tuple[Competition, Competition]:  # type: ignore[no-untyped-def]
    """The short scenario with and without ``scale_for_vendors``, sandboxed, every vendor in
    shadow (the runs alone would double the time and add nothing the shadows do not show)."""
    plain = compete(short, alone=False, hosting=Hosting())
    scaled = compete(short.model_copy(update={"scale_for_vendors": True}), alone=False,
                     hosting=Hosting())
    return plain, scaled


def test_scaled_runs_are_marked(both) -> None:  # type: ignore[no-untyped-def]
    plain, scaled = both
    assert (plain.scaled_for_vendors, scaled.scaled_for_vendors) == (False, True)
    assert scaled.platform.hosting == plain.platform.hosting
    assert set(scaled.platform.hosting.values()) == {"site", "sandboxed"}


def test_the_same_controllers_are_selected(both) -> None:  # type: ignore[no-untyped-def]
    plain, scaled = both
    assert scaled.refused == plain.refused == {}
    p, s = plain.platform, scaled.platform
    assert s.selected == p.selected and len(set(p.selected)) > 1   # handovers did happen
    assert [h.winner for h in s.horizons] == [h.winner for h in p.horizons]
    assert [(e.k, e.kind, e.controller) for e in s.events] == [
        (e.k, e.kind, e.controller) for e in p.events]
    assert any(e.kind == "constraints" for e in p.events)


def test_every_score_agrees(both) -> None:  # type: ignore[no-untyped-def]
    plain, scaled = both
    for hp, hs in zip(plain.platform.horizons, scaled.platform.horizons, strict=True):
        assert hs.scores.keys() == hp.scores.keys() and len(hp.scores) == 4
        for name, sp in hp.scores.items():
            ss = hs.scores[name]
            assert (ss.eligible, ss.violations, ss.faults) == (sp.eligible, sp.violations,
                                                               sp.faults)
            assert ss.index == pytest.approx(sp.index, rel=REL)
    np.testing.assert_allclose(scaled.platform.sse, plain.platform.sse, rtol=REL)


def test_trajectories_agree(both) -> None:  # type: ignore[no-untyped-def]
    plain, scaled = both
    p, s = plain.platform, scaled.platform
    np.testing.assert_allclose(s.y, p.y, rtol=0, atol=Y_TOL)
    np.testing.assert_allclose(s.u, p.u, rtol=0, atol=U_TOL)
    assert s.shadow_y.keys() == p.shadow_y.keys()
    for name in p.shadow_y:
        np.testing.assert_allclose(s.shadow_y[name], p.shadow_y[name], rtol=0, atol=Y_TOL)
        np.testing.assert_allclose(s.shadow_u[name], p.shadow_u[name], rtol=0, atol=U_TOL)
