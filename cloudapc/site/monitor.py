"""Fault detection on site: every measurement and every actuator move is checked before use.

Sensors (per output, every sample), against the site's one-sample prediction of the model from
the last trusted values, the applied input and the disturbance:

- ``non-finite``: NaN or infinite;
- ``range``: outside the signal's bounds widened by ``RANGE_MARGIN`` of its range each side (a
  sensor's range is wider than the operating bounds, which the plant may cross), where the
  model does not put the process out there too (a controller can drive a plant that far);
- ``jump``: further from the prediction than ``tolerance`` x range (no process moves that fast);
- ``stuck``: bit for bit the previous reading, when the reading moved a sample before and the
  model says the process is still moving (a continuous process comes to rest smoothly: its last
  change before it stands still is a rounding error, not a step to zero); or, frozen for a while,
  when the model's predicted motion changes (an input or the disturbance moved; at rest under
  plant/model mismatch the model predicts a steady drift, which a frozen reading does not
  contradict).

A signal that fails one is faulty: the site uses the model's estimate in its place (a soft
sensor) until the fault clears, and trusts the reading as it reads from then on. A jump clears
when the reading agrees with the estimate again for ``clear_samples`` samples in a row (the spike
is over); a lasting offset, when the reading has moved as the model moves it for
``LASTING x clear_samples`` samples (the open-loop estimate drifts with the plant/model mismatch:
by then a consistent reading is the better guess). Every other fault clears when the reading has
behaved like the process for ``clear_samples`` samples (finite, in range, moving from its
previous reading as the model moves it, and for a stuck sensor moving at all), but for a
reading that was missing (``non-finite``): it is trusted again as soon as two fresh readings
agree with each other as the model moves the process (the estimate that stood in for it may
have drifted far: nothing fresher is to be had). How long each output has stood on the
estimate is counted (:attr:`SiteMonitor.estimated`), for the site to bound. Actuators: the
position read back must match the command (``actuator``). docs/faults.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from cloudapc.model import PlantModel, rk4_step

#: a sensor's range: the operating bounds widened by this share of the range on each side
RANGE_MARGIN = 0.1
#: the model must move a signal by more than this share of its range for a frozen reading to
#: count as stuck (at rest a frozen reading is indistinguishable, and harmless)
STUCK_SHARE = 1e-6
#: an actuator read back further than this share of its range from its command is faulty
ACTUATOR_SHARE = 1e-6
#: a reading offset since a jump is taken for the truth after this many times clear_samples
LASTING = 10


@dataclass(frozen=True, slots=True)
class Finding:
    """A fault found on ``signal`` by ``check``: what was read and what was expected."""

    signal: str
    check: str
    reading: float
    expected: float

    def text(self) -> str:
        return (f"{self.check} on {self.signal}: read {self.reading:.6g}, expected about "
                f"{self.expected:.6g}")


@dataclass(frozen=True, slots=True)
class Reading:
    """One sample's measurements as the site uses them: readings where trusted, the model's
    estimate where not; the signals not trusted now; what was found and what cleared."""

    y: list[float]
    faulty: frozenset[str]
    found: list[Finding]
    cleared: list[str]


class StuckCheck:
    """The ``stuck`` check of each output: a reading frozen bit for bit while the model says the
    process moves. ``still``: per output, the least motion (in its units) that counts as moving."""

    def __init__(self, still: list[float]) -> None:
        self.still = still
        self.before: list[float] | None = None  # the readings two samples ago
        self.motion: list[float] = [0.0] * len(still)  # the motion the model predicted last
        self.frozen: dict[int, float] = {}  # output read frozen -> the motion predicted before

    def stuck(self, j: int, v: float, last: list[float] | None, motion: float) -> bool:
        """Whether output ``j``'s reading ``v`` (trusted, in range, no jump) is stuck: ``last``
        the readings a sample ago, ``motion`` the change the model predicts over the last
        sample."""
        if last is None or v != last[j]:
            self.frozen.pop(j, None)
            return False
        if j not in self.frozen:  # frozen from this sample: was it moving, and still is?
            self.frozen[j] = self.motion[j]
            was_moving = (self.before is not None
                          and abs(last[j] - self.before[j]) > self.still[j])
            if was_moving and abs(motion) > self.still[j]:
                return True
        # frozen at rest: stuck once the model says the process moves otherwise than it did
        return abs(motion - self.frozen[j]) > self.still[j]

    def advance(self, last: list[float] | None, motion: list[float]) -> None:
        """A sample judged: ``last`` (the readings a sample ago) becomes two samples ago, and
        ``motion`` what the model predicted over it."""
        self.before, self.motion = last, motion


class JumpCheck:
    """The ``jump`` check of each output: a reading further than ``tolerance`` (per output, in
    its units) from the model's prediction. After a jump, it counts the samples the reading has
    moved as the model moves it: an offset that lasts ``LASTING x clear_samples`` of them is
    taken for the truth (the open-loop estimate drifts with the plant/model mismatch)."""

    def __init__(self, tolerance: list[float], clear_samples: int) -> None:
        self.tolerance = tolerance
        self.lasting = LASTING * clear_samples
        self.consistent: dict[int, int] = {}  # faulty output -> samples moving as the model says

    def jumped(self, j: int, v: float, p: float) -> bool:
        """Whether output ``j``'s reading ``v`` is further from ``p`` than its tolerance."""
        return abs(v - p) > self.tolerance[j]

    def agrees(self, j: int, v: float, p: float) -> bool:
        """Whether output ``j``'s reading ``v`` is within its tolerance of ``p``."""
        return abs(v - p) <= self.tolerance[j]

    def watch(self, j: int) -> None:
        """Output ``j`` found faulty: its count starts."""
        self.consistent[j] = 0

    def follow(self, j: int, sound: bool) -> None:
        """After a jump on ``j``: one more sample moving as the model moves it, or none."""
        self.consistent[j] = self.consistent[j] + 1 if sound else 0

    def lasts(self, j: int) -> bool:
        """Whether ``j``'s reading has moved as the model moves it long enough to be trusted."""
        return self.consistent[j] >= self.lasting

    def forget(self, j: int) -> None:
        """Output ``j`` trusted again."""
        del self.consistent[j]


class ActuatorCheck:
    """The ``actuator`` check: each position read back (``names``, the inputs) against its
    command, within ``tolerance`` (per input, in its units); a mismatch is a fault, cleared
    after ``clear_samples`` samples of positions that follow their commands."""

    def __init__(self, names: list[str], tolerance: list[float], clear_samples: int) -> None:
        self.names, self.tolerance, self.clear_samples = names, tolerance, clear_samples
        self.cause: dict[int, str] = {}  # faulty input -> the check that found it
        self.passed: dict[int, int] = {}  # faulty input -> samples passed in a row

    @property
    def faulty(self) -> list[str]:
        """The inputs not trusted now."""
        return [self.names[i] for i in self.cause]

    def check(self, command: Sequence[float], actual: Sequence[float]
              ) -> tuple[list[Finding], list[str]]:
        """The positions ``actual`` read back after ``command``: what was found, what cleared."""
        found: list[Finding] = []
        cleared: list[str] = []
        for i, (c, a) in enumerate(zip(command, actual, strict=True)):
            ok = abs(a - c) <= self.tolerance[i]
            if i not in self.cause:
                if not ok:
                    self.cause[i], self.passed[i] = "actuator", 0
                    found.append(Finding(self.names[i], "actuator", a, c))
                continue
            self.passed[i] = self.passed[i] + 1 if ok else 0
            if self.passed[i] >= self.clear_samples:
                del self.cause[i], self.passed[i]
                cleared.append(self.names[i])
        return found, cleared


class SiteMonitor:
    """Checks sensors and actuators sample by sample; ``model`` is the site's (nominal) model."""

    def __init__(self, model: PlantModel, tolerance: float, clear_samples: int) -> None:
        self.model = model
        self.out = list(model.output_states)
        self.names = [s.name for s in model.outputs]
        span = [s.hi - s.lo for s in model.outputs]
        self.lo = [s.lo - RANGE_MARGIN * w for s, w in zip(model.outputs, span, strict=True)]
        self.hi = [s.hi + RANGE_MARGIN * w for s, w in zip(model.outputs, span, strict=True)]
        self.jumps = JumpCheck([tolerance * w for w in span], clear_samples)
        self.stuck = StuckCheck([STUCK_SHARE * w for w in span])
        self.actuator = ActuatorCheck([s.name for s in model.inputs],
                                      [ACTUATOR_SHARE * (s.hi - s.lo) for s in model.inputs],
                                      clear_samples)
        self.clear_samples = clear_samples
        self.x: list[float] = model.x_nominal.tolist()  # trusted state (estimate where faulty)
        self.raw: list[float] | None = None   # the readings a sample ago
        self.cause: dict[int, str] = {}  # faulty output -> the check that found it
        self.passed: dict[int, int] = {}  # faulty output -> samples passed in a row
        #: samples each output has stood on the estimate, in a row (0: read and trusted)
        self.estimated: list[int] = [0] * model.n_y

    @property
    def faulty(self) -> frozenset[str]:
        """Every signal (output or input) not trusted now."""
        return frozenset([self.names[j] for j in self.cause] + self.actuator.faulty)

    def first(self, z: Sequence[float]) -> Reading:
        """The readings at the start, checked against the nominal point (nothing moved yet)."""
        prediction = [self.x[i] for i in self.out]
        return self._judge(z, prediction, prediction, [0.0] * len(z))

    def sensors(self, z: Sequence[float], u_prev: Sequence[float],
                d_prev: Sequence[float], repeat: bool = False) -> Reading:
        """The readings ``z`` after the plant was driven by ``u_prev`` (as the actuators moved)
        under disturbance ``d_prev`` over the last sample; ``repeat``: of the plant's sample
        the last readings were of, so that a reading frozen since is not judged stuck."""
        u, d, dt = list(u_prev), list(d_prev), self.model.dt
        before = [self.x[i] for i in self.out]
        x_raw = list(self.x)  # the last readings as they came, for a faulty signal's own story
        if self.raw is not None:
            for j in self.cause:
                if math.isfinite(self.raw[j]):
                    x_raw[self.out[j]] = self.raw[j]
        self.x = rk4_step(self.model, self.x, u, d, dt)
        prediction = [self.x[i] for i in self.out]
        own = ([rk4_step(self.model, x_raw, u, d, dt)[i] for i in self.out] if self.cause
               else prediction)
        motion = [p - b for p, b in zip(prediction, before, strict=True)]
        return self._judge(z, prediction, own, motion, repeat)

    def _judge(self, z: Sequence[float], prediction: list[float], own: list[float],
               motion: list[float], repeat: bool = False) -> Reading:
        found: list[Finding] = []
        cleared: list[str] = []
        y: list[float] = []
        jumps = self.jumps
        for j, (v, p) in enumerate(zip(z, prediction, strict=True)):
            if j not in self.cause:
                check = self._check(j, v, p, motion[j], repeat)
                if check is None:
                    y.append(v)
                else:
                    self.cause[j], self.passed[j] = check, 0
                    jumps.watch(j)
                    found.append(Finding(self.names[j], check, v, p))
                    y.append(p)
                continue
            sound = self._sound(j, v, own[j])
            if self.cause[j] == "jump":
                agrees = sound and jumps.agrees(j, v, p)
                self.passed[j] = self.passed[j] + 1 if agrees else 0
                jumps.follow(j, sound)
            else:
                self.passed[j] = self.passed[j] + 1 if sound else 0
            # a reading back from missing: the first fresh one it agrees with is its proof
            need = 1 if self.cause[j] == "non-finite" else self.clear_samples
            if self.passed[j] >= need or jumps.lasts(j):
                del self.cause[j], self.passed[j]
                jumps.forget(j)
                cleared.append(self.names[j])
                y.append(v)  # trusted again as it reads: the estimate may have drifted
            else:
                y.append(p)
        for j, i in enumerate(self.out):
            self.x[i] = y[j]
            self.estimated[j] = self.estimated[j] + 1 if j in self.cause else 0
        if not repeat:  # the stuck check's history: distinct samples of the plant's only
            self.stuck.advance(self.raw, motion)
        self.raw = list(z)
        return Reading(y=y, faulty=self.faulty, found=found, cleared=cleared)

    def _check(self, j: int, v: float, p: float, motion: float, repeat: bool) -> str | None:
        """Why a trusted signal's reading ``v`` is faulty (None: it is not); ``p`` the model's
        prediction, ``motion`` the change the model predicts over the last sample; ``repeat``:
        the plant's sample read last time again (frozen by the site's lateness, not stuck)."""
        if not math.isfinite(v):
            return "non-finite"
        if not self.lo[j] <= v <= self.hi[j] and self.lo[j] <= p <= self.hi[j]:
            return "range"  # (where the model puts the process out there too, it may be)
        if self.jumps.jumped(j, v, p):
            return "jump"
        if repeat:
            return None
        return "stuck" if self.stuck.stuck(j, v, self.raw, motion) else None

    def _sound(self, j: int, v: float, own: float) -> bool:
        """A faulty signal's reading ``v`` behaves like the process again: finite, in range,
        moving as the model moves it from the previous reading (``own``), not frozen."""
        if not (math.isfinite(v) and self.lo[j] <= v <= self.hi[j]):
            return False
        if self.raw is None or not math.isfinite(self.raw[j]):
            return False  # back from NaN: one reading tells nothing yet
        if self.cause[j] == "stuck" and v == self.raw[j]:
            return False  # a frozen sensor is suspect until it moves again
        return self.jumps.agrees(j, v, own)

    def actuators(self, command: Sequence[float], actual: Sequence[float]) -> Reading:
        """The actuators' positions read back after ``command``; a mismatch is a fault, cleared
        after ``clear_samples`` samples of positions that follow their commands."""
        found, cleared = self.actuator.check(command, actual)
        return Reading(y=list(actual), faulty=self.faulty, found=found, cleared=cleared)
