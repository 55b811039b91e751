"""Running the kit: which plugin, which plant, which checks, and the report.

A run's experiments look like a competition to the plugin: its real plant has an input-gain
mismatch drawn from the run's seed (``plant.Mismatch``), and every tick carries the shadow
observation of its own loop on the nominal model beside the real one. The seed is in the
report; ``seed=`` (``--seed``) runs the same plant again.

One harness serves the run: the sandboxes the checks will ask for start ahead, in the
background, and a check that does not need a fresh instance carries on with the one the previous
passed check left; a failed check's sessions are closed, so one failure cannot spoil the next
(``sessions.py``). A check that does not apply is *skipped with its reason*, never dropped: the
report always counts what ran, passed, failed and was skipped. Expected failures are strict: a
check declared to fail that passes is reported (``xpassed``) and fails the run, so a
declaration never outlives its reason.
"""

from __future__ import annotations

import atexit
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from cloudapc.conformance.checks import CHECKS, Check, CheckFailed, CheckSkipped
from cloudapc.conformance.harness import Harness, Target
from cloudapc.conformance.loops import Loop
from cloudapc.conformance.plant import Mismatch, new_seed
from cloudapc.market import SandboxSettings, SessionError, find_plugin
from cloudapc.market.discovery import PluginEntry
from cloudapc.market.isolation import isolation
from cloudapc.market.store import StoreError, install
from cloudapc.market.trust import Admission, TrustStore
from cloudapc.model import PlantModel, get_plant
from cloudapc.protocol import ENTRY_POINT_GROUP
from cloudapc.scenarios.schema import DEFAULT_W_E
from cloudapc.site import LOCAL_PI_NAME

Status = Literal["passed", "failed", "skipped", "xfailed", "xpassed", "error"]
#: 3: instances carried on between checks, started ahead; 4: runs that look like a competition
#: (a drawn plant mismatch, every tick with a shadow observation of its own), so that a plugin
#: gated on telling the kit apart is checked as it competes; the step responses observe first;
#: stability judges where a loop comes to rest; work between ticks fails latency. A pass under
#: 3 says nothing of such a plugin.
KIT_VERSION = "4"


class KitError(ValueError):
    """Bad use of the kit (an unknown check, a path that is not a plugin); one line."""


@dataclass(frozen=True)
class Result:
    check: str
    kind: str
    status: Status
    message: str
    seconds: float
    #: the step response of every output, from the check that measured them (``bandwidth``)
    loops: tuple[Loop, ...] = ()
    #: the seed of the real plant the check ran on (None: the nominal model)
    seed: int | None = None


@dataclass
class Report:
    target: str
    plant: str
    results: list[Result] = field(default_factory=list)
    #: what held around the plugin's sandboxes (None: the site's own controller, in process)
    isolation: dict[str, Any] | None = None
    #: sandboxes started for the run
    starts: int = 0
    #: the run's real plant: the seed it was drawn from and its input gains
    mismatch: Mismatch | None = None

    @property
    def seed(self) -> int | None:
        return None if self.mismatch is None else self.mismatch.seed

    @property
    def counts(self) -> dict[str, int]:
        c = Counter(r.status for r in self.results)
        return {"ran": sum(c[s] for s in ("passed", "failed", "xfailed", "xpassed", "error")),
                **{s: c[s] for s in ("passed", "failed", "skipped", "xfailed", "xpassed",
                                     "error")}}

    @property
    def hard_failures(self) -> list[Result]:
        """What makes the run fail: a hard check failed, any check errored or passed against
        its expected failure."""
        return [r for r in self.results if r.status in ("error", "xpassed")
                or (r.status == "failed" and r.kind == "hard")]

    @property
    def loops(self) -> tuple[Loop, ...]:
        """The step response of every output, if a check of this run measured them."""
        return next((r.loops for r in self.results if r.loops), ())

    @property
    def ok(self) -> bool:
        return bool(self.results) and self.counts["ran"] > 0 and not self.hard_failures

    def real_plant(self) -> dict[str, Any] | None:
        """The run's real plant for the JSON report: its seed and every input's gain."""
        if self.mismatch is None:
            return None
        names = [s.name for s in get_plant(self.plant).inputs]
        return {"seed": self.mismatch.seed,
                "input_gains": dict(zip(names, self.mismatch.gains, strict=True))}

    def as_json(self) -> dict[str, Any]:
        return {"target": self.target, "plant": self.plant, "kit_version": KIT_VERSION,
                "ok": self.ok, "counts": self.counts, "starts": self.starts,
                "seed": self.seed, "real_plant": self.real_plant(),
                "results": [{k: v for k, v in asdict(r).items() if k not in ("loops", "seed")}
                            for r in self.results],
                "loops": [lp.as_json() for lp in self.loops], "isolation": self.isolation}


def check_names() -> list[str]:
    return [c.name for c in CHECKS]


def select_checks(names: Sequence[str] | None = None, kind: str | None = None) -> list[Check]:
    known = {c.name: c for c in CHECKS}
    unknown = [n for n in names or () if n not in known]
    if unknown:
        raise KitError(f"no check named {', '.join(map(repr, unknown))}; the checks are "
                       f"{', '.join(known)}")
    chosen = [known[n] for n in names] if names else list(CHECKS)
    return [c for c in chosen if kind is None or c.kind == kind]


def install_path(path: Path, into: Path) -> list[PluginEntry]:
    """Install a plugin's wheel, or the wheel ``pip wheel`` builds of its source tree, into a
    plugin store at ``into``, as a site's ``cloudapc-market install`` would (unsigned taken:
    the ``signature`` check judges that); the controller plugins it brings."""
    if not path.exists():
        raise KitError(f"{path} does not exist: give an installed plugin's name, or the folder "
                       f"or wheel of one")
    wheel = path
    if path.is_dir():
        if not (path / "pyproject.toml").exists() and not (path / "setup.py").exists():
            raise KitError(f"{path} has no pyproject.toml: not a plugin's source tree")
        built = into / "wheels"
        proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
                               "--disable-pip-version-check", "-w", str(built), str(path)],
                              capture_output=True, text=True, timeout=600)
        wheels = sorted(built.glob("*.whl"))
        if proc.returncode != 0 or len(wheels) != 1:
            last = (proc.stderr.strip().splitlines() or ["pip built no single wheel"])[-1]
            raise KitError(f"{path} could not be built into a wheel to check it: {last}")
        wheel = wheels[0]
    try:
        s = install(str(wheel), TrustStore.load(), allow_unsigned=True, root=into / "store")
    except StoreError as exc:
        raise KitError(f"{path} could not be installed to check it: {exc}") from None
    return [PluginEntry(ep.name, ep.value, s.distribution, s.version, ep, home=str(s.folder))
            for ep in s.dist.entry_points if ep.group == ENTRY_POINT_GROUP]


def resolve(what: str, workdir: Path | None = None) -> Target:
    """``local-pi``, an installed plugin's name, or the path of a plugin's tree or wheel."""
    if what == LOCAL_PI_NAME:
        return Target(LOCAL_PI_NAME, None)
    if "/" in what or what.endswith(".whl") or what in (".", ".."):
        if workdir is None:  # removed when the process ends
            workdir = Path(tempfile.mkdtemp(prefix="cloudapc-kit-"))
            atexit.register(shutil.rmtree, workdir, ignore_errors=True)
        found = install_path(Path(what), workdir)
        if len(found) > 1:
            raise KitError(f"{what} brings {len(found)} controllers "
                           f"({', '.join(p.name for p in found)}); check one at a time by name")
        return Target(found[0].name, found[0])
    # the store's, or the environment's: a vendor checks its plugin where it develops it
    return Target(what, find_plugin(what, environment=True))  # UnknownPlugin lists them


def parse_expected(items: Sequence[str]) -> dict[str, str]:
    out = {}
    for item in items:
        name, sep, reason = item.partition("=")
        if not sep or not name.strip() or not reason.strip():
            raise KitError(f"--expected-fail {item!r}: write CHECK=REASON, e.g. "
                           f"latency='our solver is slow, fixing in 2.1'")
        out[name.strip()] = reason.strip()
    select_checks(list(out))  # every name must be a check
    return out


def run_one(check: Check, target: Target, model: PlantModel,
            admission: Admission | None, expected: str | None = None,
            deadline_s: float | None = None, scaled: bool = False,
            sandbox: SandboxSettings | None = None, harness: Harness | None = None,
            seed: int | None = None) -> Result:
    """One check, on the sessions of ``harness`` (a kit run's) or on its own, on the real plant
    drawn from ``seed`` (a fresh one if None); never raises (a bug in the kit is an
    ``error``)."""
    t0 = time.perf_counter()
    status: Status
    h = harness
    loops: tuple[Loop, ...] = ()
    try:
        if h is None:
            h = Harness(target, model, W_e=DEFAULT_W_E.get(model.name), admission=admission,
                        deadline_s=deadline_s, scaled=scaled, settings=sandbox,
                        seed=new_seed() if seed is None else seed)
            h.plan(check.starts(model))
        message = check.run(h)
        status = "passed"
    except CheckFailed as exc:
        status, message = "failed", str(exc)
    except CheckSkipped as exc:
        status, message = "skipped", str(exc)
    except SessionError as exc:
        status, message = "failed", f"the plugin could not be started: {exc}"
    except Exception as exc:  # the kit's own bug: say so, do not blame the vendor
        status, message = "error", f"the check itself failed: {type(exc).__name__}: {exc}"
    finally:
        if h is not None:
            loops = h.measured
            if h is harness:
                h.end_check(passed=status == "passed")
            else:
                h.close()
    if expected is not None:
        if status == "failed":
            status, message = "xfailed", f"failed as expected ({expected}): {message}"
        elif status == "passed":
            status, message = "xpassed", (f"expected to fail ({expected}) but passed: remove "
                                          f"--expected-fail {check.name}; {message}")
        elif status == "skipped":
            status, message = "xpassed", (f"expected to fail ({expected}) but skipped, so the "
                                          f"expectation cannot be confirmed: {message}")
    drawn = h.plant.mismatch.seed if h is not None else seed
    return Result(check.name, check.kind, status, message, time.perf_counter() - t0, loops,
                  drawn)


def run_kit(target: Target, plant: str = "surge-tank", expected_fail: Mapping[str, str] | None
            = None, names: Sequence[str] | None = None, kind: str | None = None,
            admission: Admission | None = None,
            progress: Callable[[Result], None] | None = None,
            deadline_s: float | None = None, scaled: bool = False,
            sandbox: SandboxSettings | None = None, seed: int | None = None) -> Report:
    """Every chosen check on ``target``, in order; ``deadline_s`` is the site's tick deadline
    (default 1 % of the sample time); ``scaled``: the plugin sees the spec and every message in
    scaled units, as on a site with ``scale_for_vendors`` (docs/scaling.md). ``sandbox``: the
    plugin's sandboxes (default the production ones); a plugin that cannot be isolated is not
    run at all (:class:`IsolationUnavailable`) unless ``sandbox.allow_unisolated``. ``seed``:
    the real plant's mismatch (a fresh one if None; the report says which)."""
    sandbox = sandbox or SandboxSettings()
    isolated = None if target.is_site else isolation(sandbox)  # fails closed
    try:
        model = get_plant(plant)
    except ValueError as exc:
        raise KitError(str(exc)) from None
    expected = dict(expected_fail or {})
    select_checks(list(expected))
    chosen = select_checks(names, kind)
    unrun = sorted(set(expected) - {c.name for c in chosen})
    if unrun:
        raise KitError(f"--expected-fail names {', '.join(unrun)}, which this run does not "
                       f"check: it could never be confirmed")
    if admission is None:
        admission = Admission(TrustStore.load())
    if seed is not None and seed < 0:
        raise KitError(f"--seed {seed}: a seed is a non-negative integer")
    h = Harness(target, model, W_e=DEFAULT_W_E.get(model.name), admission=admission,
                deadline_s=deadline_s, scaled=scaled, settings=sandbox,
                seed=new_seed() if seed is None else seed)
    report = Report(target.name, plant, isolation=None if isolated is None else isolated.as_json(),
                    mismatch=h.plant.mismatch)
    try:
        h.plan(sum(c.starts(model) for c in chosen))
        for c in chosen:
            result = run_one(c, target, model, admission, expected.get(c.name), deadline_s,
                             scaled, sandbox, harness=h)
            report.results.append(result)
            if progress is not None:
                progress(result)
    finally:
        h.close()
        report.starts = h.starts
    return report
