"""The reference inverse vendor's design against the seed's eq. controller_2."""

from __future__ import annotations

import numpy as np
import pytest
from cloudapc_vendor_inverse import ModifiedInverse

from cloudapc.model import SURGE_TANK
from cloudapc.model.spec import plant_spec
from cloudapc.protocol import Observation


@pytest.fixture(scope="module")
def spec():
    return plant_spec(SURGE_TANK, [1e-3, 1.0])


def test_design_is_eq_controller_2(spec):
    A, B, C, D = ModifiedInverse().design(spec)
    np.testing.assert_array_equal(A, np.zeros((2, 2)))
    np.testing.assert_array_equal(B, np.eye(2))
    np.testing.assert_allclose(D, 100.0 * np.array([[0.8, 20.0], [0.2, -20.0]]), rtol=1e-9)
    seed_C = np.array([[100 * 0.8 * 41.3, 100 * 20 * 75], [100 * 0.2 * 165, -100 * 20 * 75]])
    np.testing.assert_allclose(C, seed_C, rtol=2e-3)


def test_design_without_the_extra_integral_is_the_ideal_inverse(spec):
    """eq. controller_1: C = -k B^-1 A, D = k B^-1, so that G_c G_p = (k/s) I."""
    A, B, C, D = ModifiedInverse().design(spec)
    A_p, B_p = np.array(spec.linear.A), np.array(spec.linear.B)
    s = 7.0j
    Gp = np.linalg.inv(s * np.eye(2) - A_p) @ B_p
    Gc = C @ np.linalg.inv(s * np.eye(2) - A) @ B + D
    L = Gc @ Gp
    # the added integral (33/s on the volume column) is the only departure from (100/s) I
    Gc_ideal = Gc - np.array([[33.0 * 100, 0.0], [33.0 * 100, 0.0]]) / s
    np.testing.assert_allclose(Gc_ideal @ Gp, 100.0 / s * np.eye(2), atol=1e-9)
    assert not np.allclose(L, 100.0 / s * np.eye(2))


def test_controller_handover_is_bumpless(spec):
    ctl = ModifiedInverse()
    ctl.init(spec)
    obs = Observation(k=5, t=0.01, y=(10.2, 1.39), r=(10.0, 1.4), u_prev=(650.0, 180.0))
    ctl.handover(obs)
    u = ctl.step(obs)
    np.testing.assert_allclose(u, [650.0, 180.0], rtol=1e-12, atol=1e-9)
