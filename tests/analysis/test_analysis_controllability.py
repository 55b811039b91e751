"""The controllability analysis against the seed's appendix "Surge Tank Model Input/Output
Controllability Analysis", and the numerics on systems whose answers are known by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cloudapc.analysis import (
    SCALING_RULES,
    Analysis,
    AnalysisReport,
    analyze,
    frequency_response,
    invariant_zeros,
    modes,
    residues,
    rga,
    to_report,
    transfer_strings,
)
from cloudapc.cli import build_parser
from cloudapc.model import get_plant


@pytest.fixture(scope="module")
def tank() -> Analysis:
    return analyze(get_plant("surge-tank"))


@pytest.fixture(scope="module")
def report(tank: Analysis) -> AnalysisReport:
    return to_report(tank)


# -- modal/state controllability and observability ------------------------------------------
def test_controllability_matrix_is_the_seeds(tank: Analysis) -> None:
    np.testing.assert_allclose(tank.structure.controllability,
                               [[1.0, 1, 0, 0], [0.01, -0.04, -0.75, 3]], atol=1e-12)
    assert tank.structure.controllability_rank == 2 and tank.structure.controllable


def test_observability_matrix_is_the_seeds(tank: Analysis) -> None:
    np.testing.assert_allclose(tank.structure.observability, [[1, 0], [0, 1], [0, 0], [0, -75]],
                               atol=1e-12)
    assert tank.structure.observability_rank == 2 and tank.structure.observable


def test_poles_and_eigenvectors(tank: Analysis) -> None:
    np.testing.assert_allclose(tank.modes.poles, [0, -75], atol=1e-12)
    np.testing.assert_allclose(tank.modes.eigenvectors, np.eye(2), atol=1e-12)  # v1 = e1, v2 = e2


def test_no_multivariable_zeros(tank: Analysis) -> None:
    assert tank.modes.zeros.shape == (0,)


# -- RGA: singular at steady state for the integrator, constant at every frequency -----------
def test_rga_at_a_low_and_a_high_frequency(tank: Analysis) -> None:
    seed = [[0.8, 0.2], [0.2, 0.8]]
    assert tank.omega[0] == pytest.approx(0.01) and tank.omega[-1] == pytest.approx(1e4)
    np.testing.assert_allclose(tank.rga.low, seed, atol=1e-12)
    np.testing.assert_allclose(tank.rga.high, seed, atol=1e-9)
    assert tank.rga.constant and tank.rga.max_imag < 1e-12


def test_rga_is_the_seeds_analytic_product_at_any_frequency() -> None:
    lin = get_plant("surge-tank").linearise()
    for w in (1e-3, 1.0, 75.0, 1e5):
        s = 1j * w
        G = frequency_response(lin.A, lin.B, lin.C, lin.D, np.array([w]))[0]
        inv_t = np.array([[0.8 * s, 0.2 * s], [20 * (s + 75), -20 * (s + 75)]])  # eq. RGA_plant
        np.testing.assert_allclose(G * inv_t, [[0.8, 0.2], [0.2, 0.8]], atol=1e-9)
        np.testing.assert_allclose(rga(G), [[0.8, 0.2], [0.2, 0.8]], atol=1e-9)


# -- scaling and the scaled models ----------------------------------------------------------
def test_scaling_matrices_follow_the_seeds_figures(tank: Analysis) -> None:
    s = tank.scaling
    assert s.rule == "directional"
    np.testing.assert_allclose(s.D_y, [7, 0.1])
    np.testing.assert_allclose(s.D_u, [600, 150])  # q_i up to 1200, q_w down to 0
    np.testing.assert_allclose(s.D_d, [0.5])
    np.testing.assert_array_equal(s.input_direction, [1, -1])
    np.testing.assert_array_equal(s.disturbance_direction, [1])


def test_scaled_plant_and_disturbance_models(tank: Analysis, report: AnalysisReport) -> None:
    assert report.scaled_plant == [["85.71/s", "21.43/s"], ["60/(s+75)", "-60/(s+75)"]]
    assert report.scaled_disturbance == [["0"], ["300/(s+75)"]]
    assert tank.scaled.plant is not None and tank.scaled.disturbance is not None
    (p0, p75) = tank.scaled.plant
    assert (p0.pole, p75.pole) == (0, -75)
    np.testing.assert_allclose(p0.R, [[600 / 7, 150 / 7], [0.0, 0.0]], atol=1e-9)
    np.testing.assert_allclose(p75.R, [[0, 0], [60, -60]], atol=1e-9)
    (d75,) = tank.scaled.disturbance
    assert d75.pole == -75
    np.testing.assert_allclose(d75.R, [[0], [300]], atol=1e-9)


def test_scaled_frequency_response_is_the_transfer_functions(tank: Analysis) -> None:
    w = np.array([0.3, 30.0, 3000.0])
    Gp, Gd = tank.scaled_response(w)
    for k, wk in enumerate(w):
        s = 1j * wk
        np.testing.assert_allclose(
            Gp[k], [[85.714285714 / s, 21.428571429 / s], [60 / (s + 75), -60 / (s + 75)]],
            rtol=1e-9)
        np.testing.assert_allclose(Gd[k], [[0], [300 / (s + 75)]], rtol=1e-9, atol=1e-12)


def test_disturbance_singular_value_and_its_crossover(tank: Analysis) -> None:
    scaled = tank.scaled
    assert scaled.sigma_disturbance[0, 0] == pytest.approx(300 / 75, rel=1e-6)  # 4 at steady state
    assert scaled.disturbance_crossover == pytest.approx(math.sqrt(300**2 - 75**2), rel=1e-9)
    assert scaled.disturbance_crossover == pytest.approx(290.47, abs=0.01)  # the seed: "about 200"
    (at,) = tank.singular_values_at([290.4737509655563])
    assert at.disturbance[0] == pytest.approx(1.0, abs=1e-9)


def test_plant_minimum_singular_value_at_low_frequency(tank: Analysis) -> None:
    # the seed: "approximately one"; exactly 4/sqrt(17) as w -> 0: the component of the
    # density row [0.8, -0.8] orthogonal to the integrating level row [85.71, 21.43]
    assert tank.scaled.sigma_plant[0, 1] == pytest.approx(4 / math.sqrt(17), rel=1e-6)
    assert tank.scaled.sigma_plant[0, 0] == pytest.approx(math.hypot(600 / 7, 150 / 7) / 0.01,
                                                   rel=1e-6)
    assert np.all(tank.scaled.sigma_plant[:, 1] < 1.0)  # below one everywhere
    assert np.all(np.diff(tank.scaled.sigma_plant[:, 0]) < 0)  # sigma_max grows as w falls


def test_ginv_gd_is_constant_and_the_seeds(tank: Analysis, report: AnalysisReport) -> None:
    np.testing.assert_allclose(tank.rejection.ginv_gd_low, [[1], [-4]], atol=1e-9)
    np.testing.assert_allclose(tank.rejection.ginv_gd_max, [[1], [4]], atol=1e-9)
    assert tank.rejection.ginv_gd_constant and not tank.rejection.perfect
    np.testing.assert_allclose(report.ginv_gd, [[1.0], [4.0]], atol=1e-9)  # seed: magnitudes
    np.testing.assert_allclose(report.ginv_gd_signed, [[1.0], [-4.0]], atol=1e-9)


def test_unscaled_rejection_needs_q_i_up_and_q_w_down() -> None:
    lin = get_plant("surge-tank").linearise()
    for w in (0.01, 100.0):
        G = frequency_response(lin.A, lin.B, lin.C, lin.D, np.array([w]))[0]
        Gd = frequency_response(lin.A, lin.G_d, lin.C, np.zeros((2, 1)), np.array([w]))[0]
        np.testing.assert_allclose(np.linalg.solve(G, Gd), [[1200], [-1200]], rtol=1e-9)


def test_the_literal_reading_gives_other_figures() -> None:
    lit = analyze(get_plant("surge-tank"), rule="literal")
    np.testing.assert_allclose(lit.scaling.D_u, [300, 150])
    np.testing.assert_array_equal(lit.scaling.input_direction, [0, 0])
    assert lit.scaled_plant_strings() == [["42.86/s", "21.43/s"], ["30/(s+75)", "-60/(s+75)"]]
    np.testing.assert_allclose(np.abs(lit.rejection.ginv_gd_low), [[2], [4]], atol=1e-9)
    assert lit.scaled.sigma_plant[0, 1] == pytest.approx(2 / math.sqrt(5), rel=1e-6)


def test_unknown_rule_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown scaling rule"):
        analyze(get_plant("surge-tank"), rule="nope")  # type: ignore[arg-type]


def test_cli_scaling_choices_are_the_library_rules() -> None:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    an = sub.choices["analyze"]  # type: ignore[index]
    opt = next(a for a in an._actions if a.dest == "scaling")
    assert tuple(opt.choices) == SCALING_RULES


# -- the report -----------------------------------------------------------------------------
def test_report_round_trips_and_has_the_keys(report: AnalysisReport) -> None:
    data = report.model_dump(mode="json")
    for key in ("controllable", "observable", "poles", "zeros", "rga", "ginv_gd",
                "ginv_gd_signed", "controllability_matrix", "observability_matrix",
                "controllability_rank", "observability_rank", "scaling", "scaled_plant",
                "scaled_disturbance", "disturbance_crossover", "singular_values"):
        assert key in data, key
    assert AnalysisReport.model_validate(data) == report
    assert data["A"] == [[0.0, 0.0], [0.0, -75.0]]  # no -0 from the Jacobian
    assert data["poles"] == [{"re": 0.0, "im": 0.0}, {"re": -75.0, "im": 0.0}]
    omegas = [p["omega"] for p in data["singular_values"]]
    assert omegas == sorted(omegas) and 0.01 in omegas and 1e4 in omegas
    assert data["disturbance_crossover"] in omegas


# -- the numerics on systems known by hand --------------------------------------------------
_A = np.array([[0.0, 1.0], [-6.0, -5.0]])  # poles -2, -3
_B = np.array([[0.0], [1.0]])


def test_a_zero_of_a_siso_system() -> None:
    # (s - 1) / ((s + 2)(s + 3))
    np.testing.assert_allclose(invariant_zeros(_A, _B, np.array([[-1.0, 1.0]]),
                                               np.zeros((1, 1))), [1.0], atol=1e-9)


@pytest.mark.parametrize(("C", "expected"), [
    (np.array([[-1.0, 1.0], [-2.0, 2.0]]), [1.0]),  # both outputs vanish at s = 1
    (np.array([[-1.0, 1.0], [1.0, 0.0]]), []),      # the second output does not
])
def test_zeros_of_a_non_square_system(C: np.ndarray, expected: list[float]) -> None:
    np.testing.assert_allclose(invariant_zeros(_A, _B, C, np.zeros((2, 1))), expected,
                               atol=1e-9)


def test_an_uncontrollable_mode_is_an_invariant_zero() -> None:
    A = np.diag([-1.0, -2.0])
    z = invariant_zeros(A, np.array([[1.0], [0.0]]), np.array([[1.0, 1.0]]), np.zeros((1, 1)))
    np.testing.assert_allclose(z, [-2.0], atol=1e-9)


def test_modes_sort_slowest_first_and_normalise() -> None:
    lam, V = modes(np.array([[-3.0, 0.0], [0.0, -1.0]]))
    np.testing.assert_allclose(lam, [-1, -3])
    np.testing.assert_allclose(V, [[0, 1], [1, 0]], atol=1e-12)


def test_residues_of_a_complex_pair_and_a_jordan_block() -> None:
    A = np.array([[0.0, 1.0], [-2.0, -2.0]])  # 1 / (s^2 + 2 s + 2)
    terms = residues(A, _B, np.array([[1.0, 0.0]]))
    assert terms is not None
    assert transfer_strings(terms, np.zeros((1, 1))) == [["1/(s^2 + 2*s + 2)"]]
    assert residues(np.array([[0.0, 1.0], [0.0, 0.0]]), _B, np.array([[1.0, 0.0]])) is None


def test_repeated_poles_are_merged() -> None:
    terms = residues(np.zeros((2, 2)), np.eye(2), np.eye(2))
    assert terms is not None and len(terms) == 1
    assert transfer_strings(terms, np.zeros((2, 2))) == [["1/s", "0"], ["0", "1/s"]]
