"""The competition as plain data: the JSON report of ``cloudapc-market compete --json``."""

from __future__ import annotations

from typing import Any

from cloudapc.runtime import Competition, OracleRecord, RunResult


def _sse(run: RunResult) -> dict[str, Any]:
    names = [s.name for s in run.scenario.model.outputs]
    return {"sse": dict(zip(names, (float(v) for v in run.sse), strict=True)),
            "sse_total": run.sse_total}


def _counts(run: RunResult) -> dict[str, Any]:
    inputs = [s.name for s in run.scenario.model.inputs]
    return {
        "max_move": dict(zip(inputs, (float(v) for v in run.max_move), strict=True)),
        "violations": run.count("clamp") + run.count("output-bound"),
        "faults": run.count("fault"),
        "site_faults": run.count("site-fault"),
    }


def _fallback(run: RunResult) -> list[list[float]]:
    """The stretches the local PI drove after a fallback, ``[[start_h, end_h], ...]``."""
    return [[start, end] for start, end in run.fallback]


def _verdicts(run: RunResult) -> list[dict[str, Any]]:
    return [{"k": e.k, "t_h": e.t, "controller": e.controller, "verdict": e.verdict,
             "detail": e.detail} for e in run.events if e.kind == "fault"]


def _oracle(o: OracleRecord | None) -> dict[str, Any] | None:
    """A horizon replayed on the true plant (docs/oracle.md)."""
    if o is None:
        return None
    return {"scores": {n: s.total for n, s in o.scores.items()},
            "eligible": {n: s.eligible for n, s in o.scores.items()},
            "reasons": {n: s.reason for n, s in o.scores.items() if s.reason},
            "winner": o.winner, "agrees": o.agrees, "real_index": o.real, "regret": o.regret,
            "miss": o.miss, "missing": o.missing}


def _calibration(p: RunResult) -> dict[str, Any] | None:
    """The calibrated gains (docs/calibration.md): at the end, and at each horizon's end."""
    if p.gains is None or p.gains_std is None:
        return None
    model, sc = p.scenario.model, p.scenario
    names = [model.inputs[j].name for j in model.uncertain_gains]
    Ne = sc.horizon_samples
    at = list(range(Ne - 1, sc.n_samples, Ne))

    def gains(k: int) -> dict[str, dict[str, float]]:
        return {model.inputs[j].name: {"gain": float(p.gains[k, j]),  # type: ignore[index]
                                       "std": float(p.gains_std[k, j])}  # type: ignore[index]
                for j in model.uncertain_gains}

    return {"inputs": names, "true": {n: g for n, g in zip(
                [s.name for s in model.inputs], sc.input_gains(), strict=True) if n in names},
            "final": gains(sc.n_samples - 1),
            "horizons": [{"t_h": (k + 1) * model.dt, **gains(k)} for k in at]}


def report(c: Competition) -> dict[str, Any]:
    """Scenario, the platform's figures, each controller alone, and every horizon's scores."""
    p = c.platform
    return {
        "scenario": p.scenario.name,
        "plant": p.scenario.plant,
        "controllers": p.controllers,
        "hosting": p.hosting,
        "signatures": {n: {"status": v.status, "reason": v.reason, "key_id": v.key_id,
                           "vendor": v.vendor}
                       for n, v in c.signatures.items()},
        "refused": c.refused,
        "ledger_run": c.run_id,
        "conformance": c.conformance,
        "stability": c.stability.as_json(),
        "scaled_for_vendors": c.scaled_for_vendors,
        "vendor_model": c.vendor_model.as_json(),
        "debug_in_process": "in-process" in p.hosting.values(),
        "isolation": None if c.isolation is None else c.isolation.as_json(),
        "disturbance": "measured" if p.scenario.disturbance_measured else "estimated",
        "platform": {**_sse(p), "selected": p.selected, **_counts(p)},
        "alone": {name: {**_sse(r), **_counts(r), "fallback": _fallback(r),
                         "verdicts": _verdicts(r), "logs": r.logs}
                  for name, r in c.alone.items()},
        "logs": p.logs,
        "verdicts": _verdicts(p),
        "horizons": [
            {
                "index": h.index, "start_h": h.start, "end_h": h.end, "active": h.active,
                "scores": {n: s.total for n, s in h.scores.items()},
                "eligible": {n: s.eligible for n, s in h.scores.items()},
                "reasons": {n: s.reason for n, s in h.scores.items() if s.reason},
                "excursions": {n: s.excursion for n, s in h.scores.items() if s.excursion},
                "winner": h.winner,
                "judged": {j.controller: {"real": j.real, "predicted": j.predicted,
                                          "yardstick": j.yardstick, "samples": j.samples,
                                          "explained": j.explained, "flagged": j.flagged}
                           for j in h.judged},
                "oracle": _oracle(h.oracle),
            }
            for h in p.horizons
        ],
        "calibration": _calibration(p),
        "oracle": None if p.agreement is None and p.regret is None else {
            "agreement": p.agreement, "regret": p.regret},
        "fallback": _fallback(p),
        "events": [
            {"k": e.k, "t_h": e.t, "kind": e.kind, "controller": e.controller,
             "detail": e.detail, "verdict": e.verdict, "while_active": e.active}
            for e in p.events
        ],
    }
