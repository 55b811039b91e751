"""Selector performance indices (eqs. min sse, min sse_du, min sse total) and the policy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cloudapc.indices import IndexAccumulator, sse_per_output
from cloudapc.selector import Policy, Score, score, select

R = np.array([[10.0, 1.4], [10.0, 1.4], [10.0, 1.4]])
Y = np.array([[11.0, 1.3], [8.0, 1.4], [10.0, 1.6]])
# errors: (-1, 0.1), (2, 0), (0, -0.2)


def test_accumulator_by_hand():
    """eq. min sse and the move term of eq. min sse_du, accumulated sample by sample."""
    acc = IndexAccumulator(W_e=(1e-3, 1.0), W_u=(0.5, 2.0))
    du = np.array([[10.0, -5.0], [0.0, 2.0], [1.0, 1.0]])
    for r, y, m in zip(R, Y, du, strict=True):
        acc.add(r.tolist(), y.tolist(), m.tolist())
    assert acc.error == pytest.approx(1e-3 * (1 + 4) + (0.01 + 0.04))
    assert acc.moves == pytest.approx(0.5 * (100 + 1) + 2.0 * (25 + 4 + 1))
    flat = IndexAccumulator(W_e=(1.0, 0.0), W_u=(0.0, 0.0))
    for r, y in zip(R, Y, strict=True):
        flat.add(r.tolist(), y.tolist(), [5.0, 5.0])
    assert (flat.error, flat.moves) == (pytest.approx(5.0), 0.0)


def test_sse_per_output_by_hand():
    np.testing.assert_allclose(sse_per_output(R, Y), [5.0, 0.05])
    np.testing.assert_array_equal(sse_per_output(R, R), [0.0, 0.0])


def test_accumulator_reset():
    acc = IndexAccumulator(W_e=(1.0, 1.0), W_u=(1.0, 1.0))
    acc.add([1.0, 1.0], [0.0, 0.0], [1.0, 1.0])
    acc.violations = 2
    acc.faults.append("timeout")
    acc.reset()
    assert (acc.error, acc.moves, acc.violations, acc.faults) == (0.0, 0.0, 0, [])
    assert acc.W_e == (1.0, 1.0)
    acc.add([1.0, 1.0], [0.0, 0.5], [0.0, 0.0])
    assert acc.error == pytest.approx(1.25)


def test_accumulator_rejects_wrong_lengths():
    acc = IndexAccumulator(W_e=(1.0, 1.0), W_u=(1.0, 1.0))
    with pytest.raises(ValueError):
        acc.add([1.0], [0.0, 0.0], [0.0, 0.0])


def _acc(error=0.0, moves=0.0, violations=0, faults=()) -> IndexAccumulator:
    acc = IndexAccumulator(W_e=(1.0, 1.0), W_u=(1.0, 1.0))
    acc.error, acc.moves, acc.violations, acc.faults = error, moves, violations, list(faults)
    return acc


def test_score_clean_vendor_is_eligible():
    s = score("a", _acc(error=0.5, moves=0.2), price=2.0, horizon=0.5, policy=Policy())
    assert s.eligible and s.reason == ""
    assert s.total == pytest.approx(0.5)      # "sse": no move term, no price
    s2 = score("a", _acc(error=0.5, moves=0.2), price=2.0, horizon=0.5,
               policy=Policy(index="sse_du", price_weight=0.1))
    assert s2.move_penalty == pytest.approx(0.2)
    assert s2.price_term == pytest.approx(0.1 * 2.0 * 0.5)
    assert s2.total == pytest.approx(0.5 + 0.2 + 0.1)


def test_score_violations_make_a_vendor_ineligible():
    s = score("a", _acc(error=0.01, violations=3), price=0.0, horizon=0.5, policy=Policy())
    assert not s.eligible
    assert "3" in s.reason and "violation" in s.reason


def test_score_faults_make_a_vendor_ineligible():
    s = score("a", _acc(error=0.01, faults=["timeout at k=12"]), price=0.0, horizon=0.5,
              policy=Policy())
    assert not s.eligible
    assert "timeout at k=12" in s.reason
    assert s.faults == ("timeout at k=12",)


def test_score_non_finite_index_is_ineligible():
    s = score("a", _acc(error=math.nan), price=0.0, horizon=0.5, policy=Policy())
    assert not s.eligible and "non-finite" in s.reason


def _s(name, total, eligible=True) -> Score:
    return Score(name=name, index=total, move_penalty=0.0, price_term=0.0, violations=0,
                 faults=(), eligible=eligible, reason="" if eligible else "x")


def test_select_picks_the_lowest_eligible_total():
    scores = {n: _s(n, t) for n, t in (("pi", 0.7), ("inv", 0.3), ("lmpc", 0.2))}
    scores["nmpc"] = _s("nmpc", 0.1, eligible=False)
    d = select(scores, active="pi", fallback="pi")
    assert d.winner == "lmpc" and d.handover


def test_select_keeps_the_active_controller_on_a_tie():
    scores = {n: _s(n, t) for n, t in (("inv", 0.2), ("lmpc", 0.2), ("pi", 0.5))}
    d = select(scores, active="lmpc", fallback="pi")
    assert d.winner == "lmpc" and not d.handover
    d = select(scores, active="inv", fallback="pi")
    assert d.winner == "inv" and not d.handover


def test_select_active_stays_when_it_wins():
    scores = {n: _s(n, t) for n, t in (("inv", 0.1), ("lmpc", 0.2))}
    d = select(scores, active="inv", fallback="pi")
    assert d == type(d)(winner="inv", handover=False)


def test_select_falls_back_when_none_is_eligible():
    scores = {n: _s(n, t, eligible=False) for n, t in (("inv", 0.1), ("lmpc", 0.2))}
    d = select(scores, active="inv", fallback="local-pi")
    assert d.winner == "local-pi" and d.handover
    d = select(scores, active="local-pi", fallback="local-pi")
    assert d.winner == "local-pi" and not d.handover


def test_price_term_changes_the_ranking():
    cheap, dear = _acc(error=0.30), _acc(error=0.25)
    plain = {"inv": score("inv", cheap, 2.0, 0.5, Policy()),
             "lmpc": score("lmpc", dear, 5.0, 0.5, Policy())}
    assert select(plain, active="pi", fallback="pi").winner == "lmpc"
    pol = Policy(price_weight=0.1)
    priced = {"inv": score("inv", cheap, 2.0, 0.5, pol),
              "lmpc": score("lmpc", dear, 5.0, 0.5, pol)}
    # 0.30 + 0.1*2*0.5 = 0.40 < 0.25 + 0.1*5*0.5 = 0.50
    assert select(priced, active="pi", fallback="pi").winner == "inv"
