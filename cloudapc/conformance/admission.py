"""Admission by conformance: the platform runs the kit's hard checks on a vendor version the
first time it competes (and again for any new version, key or plant), records the outcome in the
ledger, and refuses a vendor that fails one. A signed version that passed is not checked again;
an unsigned one (``--allow-unsigned``, in development) can change under the same version number,
so it is checked every time. The ``bandwidth`` check measures every output's step response; the
figures are kept with the outcome for the stability guard (``guard.py``), so a remembered pass
from before they were kept is checked again."""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

from cloudapc.conformance.harness import Target
from cloudapc.conformance.kit import KIT_VERSION, Report, run_kit
from cloudapc.conformance.loops import Loop
from cloudapc.ledger import Ledger
from cloudapc.market import SandboxSettings
from cloudapc.market.discovery import PluginEntry
from cloudapc.market.signing import Verdict
from cloudapc.market.trust import Admission


@dataclass(frozen=True)
class Outcome:
    passed: bool
    detail: str  # "checked now: ...", "passed on <date>", or the failures
    #: every output's step response (measured now, or remembered with the pass)
    loops: tuple[Loop, ...] = ()


def _loops(text: str | None) -> tuple[Loop, ...]:
    """The figures kept in the ledger; () for none, or for a record that cannot be read."""
    if not text:
        return ()
    try:
        return tuple(Loop.from_json(item) for item in json.loads(text))
    except (ValueError, TypeError, KeyError):
        return ()


def admit(plugins: Mapping[str, PluginEntry], signatures: Mapping[str, Verdict], plant: str,
          ledger: Ledger | None, admission: Admission | None,
          announce: Callable[[list[str]], None] | None = None,
          deadline_s: float | None = None, scaled: bool = False,
          sandbox: SandboxSettings | None = None) -> dict[str, Outcome]:
    """The conformance outcome of every plugin; the unchecked ones are checked side by side.
    ``scaled``: checked in the scaled units the site hands vendors (a pass in physical units
    says nothing of a controller's tuning in scaled ones, and would show them the plant).
    ``sandbox``: the competition's sandboxes (``allow_unisolated`` carries over to the kit)."""
    out: dict[str, Outcome] = {}
    todo = []
    for name, p in plugins.items():
        verdict = signatures.get(name)
        key_id = verdict.key_id if verdict is not None and verdict.ok else None
        # only a signed version is the same code next time: an unsigned one is always checked
        known = None if ledger is None or key_id is None else ledger.conformance_passed(
            p.distribution, p.version, key_id, plant, KIT_VERSION, deadline_s, scaled)
        loops = _loops(known.loops) if known is not None else ()
        if known is not None and loops:
            out[name] = Outcome(True, f"passed the hard checks on {known.checked_at}", loops)
        else:  # never passed, or passed before its figures were kept: check (and measure)
            todo.append(name)
    if not todo:
        return out
    if announce is not None:
        announce(todo)

    def check(name: str) -> Report:
        return run_kit(Target(name, plugins[name]), plant, kind="hard", admission=admission,
                       deadline_s=deadline_s, scaled=scaled,
                       sandbox=SandboxSettings(limits=sandbox.limits,
                                               allow_unisolated=sandbox.allow_unisolated,
                                               admission=sandbox.admission)
                       if sandbox is not None else None)

    # side by side, latency too: a tick's budget is the CPU time its sandbox spends, which the
    # others' load does not change
    with ThreadPoolExecutor(max_workers=len(todo)) as pool:
        reports = dict(zip(todo, pool.map(check, todo), strict=True))
    for name, report in reports.items():
        p = plugins[name]
        failed = report.hard_failures
        seconds = sum(r.seconds for r in report.results)
        if ledger is not None:
            ledger.record_conformance({
                "name": name, "distribution": p.distribution, "version": p.version,
                "key_id": signatures[name].key_id if name in signatures else None,
                "plant": plant, "kit_version": KIT_VERSION, "deadline_s": deadline_s,
                "passed": report.ok,
                "failed": json.dumps([{"check": r.check, "message": r.message[:2000]}
                                      for r in failed]),
                "counts": json.dumps(report.counts), "seconds": seconds,
                "loops": json.dumps([lp.as_json() for lp in report.loops]),
                "scaled": int(scaled)})
        if report.ok:
            out[name] = Outcome(True, f"checked now: {report.counts['passed']} hard checks "
                                      f"passed, {report.counts['skipped']} skipped (real plant "
                                      f"of seed {report.seed})", report.loops)
        else:
            first = failed[0] if failed else None
            out[name] = Outcome(False, "failed the conformance kit: " + (
                f"{first.check}: {first.message}" if first else "no check ran") + (
                f" (and {len(failed) - 1} more)" if len(failed) > 1 else "") +
                f"; run `cloudapc-conformance {name} --seed {report.seed}`", report.loops)
    return out
