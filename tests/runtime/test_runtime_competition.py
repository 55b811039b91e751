"""The competition loop end to end: the shape of the seed's Table 2 on the case study and on a
scenario it was not tuned to, the rate limit on the real plant, and the first handover."""

from __future__ import annotations

import numpy as np
import pytest

from cloudapc.runtime import Competition, RunResult
from cloudapc.site import LOCAL_PI_NAME

MPCS = ("lmpc", "nmpc")


def _total_after_first_horizon(r: RunResult) -> float:
    """The W_e-weighted SSE from the end of the first horizon on."""
    start = r.scenario.horizon_samples + 1
    return float(np.sum((r.r[start:] - r.y[start:]) ** 2 * np.array(r.scenario.W_e)))


def _shape(c: Competition, whole_run: bool) -> None:
    """The seed's Table 2 shape. The platform always pays for its first horizon under the
    local PI; on the case study it lands within 5 % of the best controller over the whole run;
    elsewhere that first horizon may hold a large upset, so there the 5 % are checked from the
    first handover on (docs/case-study.md)."""
    p, alone = c.platform, c.alone
    assert set(alone) == {LOCAL_PI_NAME, "inverse", "lmpc", "nmpc"}
    best = min(r.sse_total for r in alone.values())
    assert p.sse_total < alone[LOCAL_PI_NAME].sse_total
    if whole_run:
        assert p.sse_total <= 1.05 * best, (p.sse_total, best)
    else:
        best_after = min(_total_after_first_horizon(r) for r in alone.values())
        assert _total_after_first_horizon(p) <= 1.05 * best_after
    v = p.scenario.model.index("outputs", "v")
    best_mpc_level = min(alone[m].sse[v] for m in MPCS)
    assert alone[LOCAL_PI_NAME].sse[v] >= 3 * best_mpc_level
    assert min(alone[m].sse_total for m in MPCS) == best  # MPC is best overall
    # applied moves never exceed the rate limit, and nothing was clamped or faulted
    u_all = np.vstack([p.scenario.model.u_nominal, p.u])
    assert np.all(np.abs(np.diff(u_all, axis=0)) <= p.scenario.model.du_max + 1e-9)
    assert p.count("clamp") == 0 and p.count("fault") == 0
    # the local PI runs the first horizon and control leaves it after
    assert p.selected[0] == LOCAL_PI_NAME
    assert p.horizons[0].winner != LOCAL_PI_NAME
    assert p.selected[1] != LOCAL_PI_NAME
    assert len(p.selected) == len(p.horizons) == round(p.scenario.duration_h /
                                                       p.scenario.horizon_h)


def test_case_study_has_the_shape_of_seed_table_2(case_study: Competition) -> None:
    _shape(case_study, whole_run=True)


def test_shape_holds_on_another_trace_with_setpoint_changes(setpoint_changes: Competition) -> None:
    _shape(setpoint_changes, whole_run=False)


def test_densities_lie_within_a_few_per_cent(case_study: Competition) -> None:
    rho = case_study.platform.scenario.model.index("outputs", "rho")
    values = [r.sse[rho] for r in case_study.alone.values()]
    assert max(values) / min(values) < 1.15


def test_unreachable_density_is_held_at_the_feed_density(case_study: Competition) -> None:
    """From 2.6 h to 3.2 h the feed (1.35) is below the set-point (1.4): the water is shut off
    and the density settles at the feed's, without any violation."""
    p = case_study.platform
    t = p.t[:-1]
    window = (t > 2.8) & (t < 3.2)
    q_w = p.scenario.model.index("inputs", "q_w")
    assert np.all(p.u[window, q_w] <= 1e-3)  # shut off, to the QP's tolerance
    rho = p.scenario.model.index("outputs", "rho")
    assert np.allclose(p.y[1:][window, rho], 1.35, atol=2e-3)


def test_handovers_are_bumpless(case_study: Competition) -> None:
    p = case_study.platform
    handovers = [e.k for e in p.events if e.kind == "handover"]
    assert handovers, "the platform should hand the plant over at least once"
    u_all = np.vstack([p.scenario.model.u_nominal, p.u])
    for k in handovers:
        jump = np.abs(u_all[k + 1] - u_all[k])
        assert np.all(jump <= 1.0), (k, jump)  # measured: well under 0.1 m3/h


def test_scores_reset_each_horizon_and_match_the_shadow_outputs(case_study: Competition) -> None:
    """The horizon index (eq. min sse) recomputed from the stored shadow trajectory."""
    p = case_study.platform
    Ne = p.scenario.horizon_samples
    W = np.array(p.scenario.W_e)
    for h in p.horizons[:3]:
        for name, s in h.scores.items():
            y = p.shadow_y[name][h.index * Ne + 1:(h.index + 1) * Ne + 1]
            r = p.r[h.index * Ne + 1:(h.index + 1) * Ne + 1]
            assert s.index == pytest.approx(float(np.sum((r - y) ** 2 * W)), rel=1e-9)


def test_shadow_copies_run_without_mismatch(case_study: Competition) -> None:
    """The selector's copy has no mismatch: the local PI's shadow and the real local PI alone
    see the same disturbance yet differ, because the real plant's water gain is 10 % higher."""
    p = case_study.platform
    alone = case_study.alone[LOCAL_PI_NAME]
    assert not np.allclose(p.shadow_y[LOCAL_PI_NAME], alone.y)
    assert np.allclose(p.shadow_y[LOCAL_PI_NAME][0], alone.y[0])


def _short(data_dir, extra: str = ""):  # type: ignore[no-untyped-def]
    from cloudapc.scenarios import parse_scenario
    text = (data_dir / "short.toml").read_text() + extra
    return parse_scenario(text, "short+")


def test_resync_puts_every_shadow_on_the_measured_plant_at_each_horizon(data_dir) -> None:  # type: ignore[no-untyped-def]
    """With ``resync_shadows``, the sample after a horizon's end integrates each shadow from the
    real plant's measurement; without it, from the shadow's own state."""
    from cloudapc.model import rk4_step
    from cloudapc.runtime import open_sessions, run, scenario_spec
    from cloudapc.scenarios import parse_scenario
    text = ('name = "resync"\nduration_h = 1.0\nhorizon_h = 0.5\n[mismatch]\nq_w = 1.3\n'
            '[disturbances]\nrho_i = [[0.0, 1.5], [0.48, 1.7]]\n')  # mid-transient at 0.5 h
    plain = parse_scenario(text)
    resync = parse_scenario(text + "[selector]\nresync_shadows = true\n")
    spec = scenario_spec(plain)
    Ne, dt = plain.horizon_samples, plain.model.dt

    def from_plant(r, name):  # type: ignore[no-untyped-def]
        return rk4_step(r.scenario.model, r.y[Ne].tolist(), r.shadow_u[name][Ne].tolist(),
                        r.d[Ne].tolist(), dt)

    a = run(resync, open_sessions(["inverse", "lmpc"], spec))
    b = run(plain, open_sessions(["inverse", "lmpc"], spec))
    for name in a.shadow_y:
        np.testing.assert_allclose(a.shadow_y[name][Ne + 1], from_plant(a, name), rtol=0,
                                   atol=1e-12)
        assert np.abs(b.shadow_y[name][Ne + 1] - from_plant(b, name)).max() > 1e-6
        np.testing.assert_array_equal(a.shadow_y[name][: Ne + 1], b.shadow_y[name][: Ne + 1])


def test_move_penalty_enters_the_index_when_asked(data_dir) -> None:  # type: ignore[no-untyped-def]
    from cloudapc.runtime import open_sessions, run, scenario_spec
    plain = _short(data_dir)
    with_du = _short(data_dir, "\n[selector]\nindex = \"sse_du\"\nW_u = [1e-6, 1e-6]\n")
    a = run(plain, open_sessions(["inverse"], scenario_spec(plain)))
    b = run(with_du, open_sessions(["inverse"], scenario_spec(with_du)))
    for ha, hb in zip(a.horizons, b.horizons, strict=True):
        for name in ha.scores:
            sa, sb = ha.scores[name], hb.scores[name]
            assert sa.move_penalty == 0.0 and sb.move_penalty > 0.0
            assert sb.index == pytest.approx(sa.index)
            assert sb.total == pytest.approx(sb.index + sb.move_penalty)


def test_constraint_changes_reach_every_controller_and_the_safety_layer(data_dir) -> None:  # type: ignore[no-untyped-def]
    """At 0.5 h the feed's upper bound drops to 650 m3/h and its rate limit to 20 m3/h per
    sample: every controller, sandboxed or not, honours it from the next move, so the safety
    layer clamps nothing and nobody is faulted."""
    from cloudapc.runtime import close_sessions, open_sessions, run, scenario_spec
    scenario = _short(data_dir, "\n[[constraints]]\nt_h = 0.5\nu_max = {q_i = 650.0}\n"
                      "du_max = {q_i = 20.0}\n")
    spec = scenario_spec(scenario)
    sessions = open_sessions(["inverse", "lmpc", "nmpc"], spec)
    try:
        r = run(scenario, sessions)
    finally:
        close_sessions(sessions)
    k0 = scenario.horizon_samples
    q_i = scenario.model.index("inputs", "q_i")
    u_all = np.vstack([scenario.model.u_nominal, r.u])
    steps = np.abs(np.diff(u_all[:, q_i]))
    assert np.all(steps[k0:] <= 20.0 + 1e-9)            # the new rate limit, from sample k0
    # from above 650 the feed comes down at 20 per sample, then stays under the new bound
    settled = k0 + int(np.ceil(max(u_all[k0, q_i] - 650.0, 0.0) / 20.0))
    assert np.all(r.u[settled:, q_i] <= 650.0 + 1e-9)
    assert r.count("clamp") == 0 and r.count("fault") == 0
    assert [e.k for e in r.events if e.kind == "constraints"] == [k0]
    for name in ("inverse", "lmpc", "nmpc"):            # the shadow loops honour it too
        shadow = np.vstack([scenario.model.u_nominal, r.shadow_u[name]])[:, q_i]
        assert np.all(np.abs(np.diff(shadow))[k0:] <= 20.0 + 1e-9)
    h1 = r.horizons[1].scores
    for name in ("inverse", "lmpc", "nmpc"):
        assert h1[name].violations == 0, h1[name].reason
    # the decoupled PI's shadow cannot hold the level with the feed cut to 650 at 20 per
    # sample when the feed density drops at 0.6 h: its level leaves the 3 m3 bound, which
    # counts in its index by how far and how long (docs/selection.md), not as a violation: it
    # never breaks an MV limit
    v = scenario.model.index("outputs", "v")
    pi = r.shadow_y["local-pi"][k0 + 1:, v]
    below = pi[pi < 3.0]
    assert h1["local-pi"].violations == 0 and below.size > 0
    assert h1["local-pi"].excursion == pytest.approx(scenario.Psi[v] * np.sum((3.0 - below) ** 2))
