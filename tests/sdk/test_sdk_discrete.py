"""Zero-order-hold discretisation (seed eqs. Phi-discrt, Gam-discrt)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from cloudapc.model import SURGE_TANK
from cloudapc.sdk import discretise

DT = 0.002


def test_integrators_give_identity_and_dt_times_B():
    B = np.array([[1.0, 2.0], [3.0, -4.0]])
    Phi, Gam = discretise(np.zeros((2, 2)), B, DT)
    np.testing.assert_allclose(Phi, np.eye(2), atol=1e-15)
    np.testing.assert_allclose(Gam, DT * B, rtol=1e-13)


def test_surge_tank_pole_at_minus_75():
    lin = SURGE_TANK.linearise()
    Phi, Gam = discretise(lin.A, lin.B, DT)
    a = np.exp(-75.0 * DT)
    np.testing.assert_allclose(Phi, [[1.0, 0.0], [0.0, a]], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(Gam[0], DT * np.array([1.0, 1.0]), rtol=1e-12)
    np.testing.assert_allclose(Gam[1], (1.0 - a) / 75.0 * np.array([0.01, -0.04]), rtol=1e-10)


def test_invertible_A_matches_the_seeds_closed_form():
    A = np.array([[-3.0, 1.0], [0.5, -2.0]])
    B = np.array([[1.0], [2.0]])
    Phi, Gam = discretise(A, B, 0.1)
    np.testing.assert_allclose(Phi, expm(A * 0.1), rtol=1e-12)
    np.testing.assert_allclose(Gam, np.linalg.solve(A, expm(A * 0.1) - np.eye(2)) @ B, rtol=1e-10)


def test_one_dimensional_B_is_a_column():
    Phi, Gam = discretise([[0.0]], [2.0], 0.5)
    assert Gam.shape == (1, 1)
    assert Gam[0, 0] == pytest.approx(1.0)


def test_bad_shapes_and_sample_time_raise():
    with pytest.raises(ValueError):
        discretise(np.zeros((3, 3)), np.zeros((2, 1)), DT)
    with pytest.raises(ValueError):
        discretise(np.zeros((2, 2)), np.zeros((2, 1)), 0.0)
    with pytest.raises(ValueError):
        discretise(np.zeros((2, 2)), np.zeros((2, 1)), -DT)
