"""In-process vendor sessions: every verb guarded, every failure of a controller a typed verdict.

A session is submitted a :class:`cloudapc.wire.Tick` and then collected: the
:class:`~cloudapc.market.TickResult` holds the shadow move, the real move, or a verdict
(``crash`` for an exception, ``protocol`` for an answer that is not numbers, ``shape`` for the
wrong length, ``non-finite`` for NaN or infinity). The hostile controllers below are written the
way a careless or malicious vendor might: each subclasses :class:`cloudapc.protocol.Controller`
with a ``ControllerInfo`` class attribute.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cloudapc.market import Budget, InProcessSession, Session, SessionError, TickResult, check_move
from cloudapc.model import SURGE_TANK
from cloudapc.model.spec import plant_spec
from cloudapc.protocol import ConstraintsUpdate, Controller, ControllerInfo, Observation
from cloudapc.site import LOCAL_PI_NAME, LocalPI
from cloudapc.wire import Tick

SPEC = plant_spec(SURGE_TANK, [1e-3, 1.0])
OBS = Observation(k=0, t=0.0, y=(10.0, 1.4), r=(10.0, 1.4), u_prev=(600.0, 150.0))
UPDATE = ConstraintsUpdate(u_min=(300.0, 0.0), u_max=(1200.0, 750.0), du_max=(50.0, 50.0))


def _info(name: str, **kw) -> ControllerInfo:
    return ControllerInfo(name=name, version="0.0.1", vendor="Hostile Ltd", **kw)


BUDGET = Budget.simulated(1.0, 1.0)


def tick(verb: str, k: int = 0) -> Tick:
    """The tick that makes a session call ``verb`` (and, for the real loop, nothing else)."""
    if verb == "shadow_step":
        return Tick(k=k, shadow=OBS, real=OBS, mode="observe")
    mode = {"step": "step", "observe": "observe", "handover": "handover"}[verb]
    return Tick(k=k, shadow=None, real=OBS, mode=mode)


def ask(session: Session, verb: str) -> tuple[list[float] | None, TickResult]:
    """Submit the tick for ``verb``, collect, and return the move that verb gave."""
    session.submit(tick(verb), BUDGET)
    res = session.collect()
    assert isinstance(res, TickResult)
    return (res.shadow_u if verb == "shadow_step" else res.u), res


class Returning(Controller):
    """Answers ``shadow_step`` and ``step`` with whatever ``answer`` is."""

    info = _info("returning")
    answer: object = None

    def __init__(self, answer: object = None) -> None:
        self.answer = answer

    def init(self, spec):
        self.spec = spec

    def shadow_step(self, obs):
        return self.answer

    def step(self, obs):
        return self.answer


class RaisesEverywhere(Controller):
    info = _info("raises")

    def init(self, spec):
        pass

    def shadow_step(self, obs):
        raise RuntimeError("shadow boom")

    def step(self, obs):
        raise ZeroDivisionError("step boom")

    def observe(self, obs):
        raise KeyError("observe boom")

    def handover(self, obs):
        raise ValueError("handover boom")

    def constraints(self, update):
        raise MemoryError("constraints boom")


class Recording(Controller):
    """Valid answers; records every verb it was called with, and counts its instances."""

    info = _info("recording")
    made = 0

    def __init__(self) -> None:
        type(self).made += 1
        self.serial = type(self).made
        self.calls: list[str] = []
        self.inits = 0

    def init(self, spec):
        self.inits += 1
        self.calls.append("init")

    def shadow_step(self, obs):
        self.calls.append("shadow_step")
        return list(obs.u_prev)

    def step(self, obs):
        self.calls.append("step")
        return list(obs.u_prev)

    def observe(self, obs):
        self.calls.append("observe")

    def handover(self, obs):
        self.calls.append("handover")


class HandoverRaises(Recording):
    info = _info("handover-raises")

    def handover(self, obs):
        super().handover(obs)
        raise RuntimeError("not licensed for this plant")


class NoInfo(Controller):
    def init(self, spec):
        pass

    def shadow_step(self, obs):
        return obs.u_prev

    def step(self, obs):
        return obs.u_prev


class InfoNotControllerInfo(NoInfo):
    info = {"name": "dict", "version": "1"}  # type: ignore[assignment]


class FutureProtocol(NoInfo):
    info = _info("future", protocol_version="2.0")


class MinorProtocol(NoInfo):
    info = _info("minor", protocol_version="1.7")


class InitRaises(NoInfo):
    info = _info("init-raises")

    def init(self, spec):
        raise NotImplementedError("only pumps are supported")


# -- construction and start ---------------------------------------------------------------------
def test_good_session_exposes_the_info():
    s = InProcessSession("vendor-x", Returning([600.0, 150.0]), 2)
    assert s.info is Returning.info
    assert s.name == "vendor-x" and s.n_u == 2 and s.hosting == "in-process"
    s.start(SPEC)
    assert s.controller.spec is SPEC


def test_the_local_pi_is_a_site_session():
    s = InProcessSession(LOCAL_PI_NAME, LocalPI, 2, hosting="site")
    assert s.hosting == "site" and isinstance(s.controller, LocalPI)
    assert s.info is LocalPI.info
    s.start(SPEC)
    u, res = ask(s, "handover")
    assert res.verdict is None and u == pytest.approx(list(OBS.u_prev))


def test_a_controller_class_is_instantiated_by_the_session():
    before = Recording.made
    s = InProcessSession("rec", Recording, 2)
    assert isinstance(s.controller, Recording) and Recording.made == before + 1
    assert s.info is Recording.info


def test_stop_makes_a_fresh_instance_of_a_class_that_start_initialises():
    s = InProcessSession("rec", Recording, 2)
    s.start(SPEC)
    first = s.controller
    s.stop()
    s.start(SPEC)                           # the fresh instance is made at the restart
    assert s.controller is not first and s.controller.serial > first.serial
    assert s.controller.inits == 1 and first.inits == 1
    u, res = ask(s, "step")
    assert res.verdict is None and u == [600.0, 150.0]


def test_stop_keeps_an_instance_handed_in_and_start_initialises_it_again():
    c = Recording()
    s = InProcessSession("rec", c, 2)
    s.start(SPEC)
    s.stop()
    s.start(SPEC)
    assert s.controller is c and c.inits == 2


@pytest.mark.parametrize("make", ["class", "instance"])
def test_controller_without_info_is_refused(make):
    with pytest.raises(SessionError, match="no-info"):
        InProcessSession("no-info", NoInfo if make == "class" else NoInfo(), 2)


@pytest.mark.parametrize("make", ["class", "instance"])
def test_info_of_the_wrong_type_is_refused(make):
    cls = InfoNotControllerInfo
    with pytest.raises(SessionError, match="ControllerInfo"):
        InProcessSession("dict-info", cls if make == "class" else cls(), 2)


def test_info_on_the_instance_only_is_refused():
    c = NoInfo()
    c.info = _info("instance")  # type: ignore[misc]
    with pytest.raises(SessionError):
        InProcessSession("instance", c, 2)


@pytest.mark.parametrize("make", ["class", "instance"])
def test_other_major_protocol_version_is_refused(make):
    with pytest.raises(SessionError) as err:
        InProcessSession("future", FutureProtocol if make == "class" else FutureProtocol(), 2)
    assert "future" in str(err.value) and "2.0" in str(err.value)


def test_same_major_protocol_version_is_accepted():
    assert InProcessSession("minor", MinorProtocol, 2).info.protocol_version == "1.7"


def test_init_that_raises_is_a_session_error_naming_the_controller():
    s = InProcessSession("init-raises", InitRaises, 2)
    with pytest.raises(SessionError) as err:
        s.start(SPEC)
    msg = str(err.value)
    assert "init-raises" in msg and "NotImplementedError" in msg and "pumps" in msg


# -- which verbs a tick calls -------------------------------------------------------------------
@pytest.mark.parametrize("shadow", [False, True], ids=["no-shadow", "shadow"])
@pytest.mark.parametrize("mode,real_verbs", [("observe", ["observe"]), ("step", ["step"]),
                                             ("handover", ["handover", "step"])])
def test_a_tick_calls_the_verbs_its_mode_asks_for(mode, real_verbs, shadow):
    s = InProcessSession("rec", Recording, 2)
    s.start(SPEC)
    s.controller.calls.clear()
    s.submit(Tick(k=3, shadow=OBS if shadow else None, real=OBS, mode=mode), BUDGET)
    res = s.collect()
    assert s.controller.calls == (["shadow_step"] if shadow else []) + real_verbs
    assert res.verdict is None and res.detail == ""
    assert res.shadow_u == ([600.0, 150.0] if shadow else None)
    assert res.u == (None if mode == "observe" else [600.0, 150.0])


def test_a_handover_that_raises_skips_the_step():
    s = InProcessSession("handover-raises", HandoverRaises, 2)
    s.start(SPEC)
    s.controller.calls.clear()
    u, res = ask(s, "handover")
    assert s.controller.calls == ["handover"]
    assert u is None and res.verdict == "crash"
    assert "handover raised RuntimeError" in res.detail and "licensed" in res.detail


# -- moves: accepted ----------------------------------------------------------------------------
@pytest.mark.parametrize("answer", [[600.0, 150.0], (600, 150), np.array([600.0, 150.0]),
                                    np.array([600, 150], dtype=np.int32)],
                         ids=["list", "tuple-of-int", "ndarray", "int-ndarray"])
@pytest.mark.parametrize("verb", ["shadow_step", "step"])
def test_well_formed_moves_are_accepted_as_floats(verb, answer):
    move, res = ask(InProcessSession("ok", Returning(answer), 2), verb)
    assert res.verdict is None and res.detail == ""
    assert move == [600.0, 150.0] and all(type(v) is float for v in move)
    checked, verdict, detail = check_move(answer, 2, verb)
    assert verdict is None and detail == "" and checked == [600.0, 150.0]
    assert all(type(v) is float for v in checked)


def test_a_move_out_of_bounds_is_not_a_session_fault():
    """Bounds and rate limits are the safety layer's business (clamped, counted as violations),
    not a malformed answer."""
    move, res = ask(InProcessSession("far", Returning([5000.0, -10.0]), 2), "step")
    assert res.verdict is None and move == [5000.0, -10.0]


# -- moves: verdicts ----------------------------------------------------------------------------
HOSTILE_ANSWERS = {
    "nan": ([float("nan"), 150.0], "non-finite", "non-finite"),
    "inf": ([600.0, math.inf], "non-finite", "non-finite"),
    "nan-ndarray": (np.array([600.0, np.nan]), "non-finite", "non-finite"),
    "too-short": ([600.0], "shape", "1 values"),
    "too-long": ([600.0, 150.0, 0.0], "shape", "3 values"),
    "empty": ([], "shape", "0 values"),
    "short-ndarray": (np.array([600.0]), "shape", "1 values"),
    "string": ("full speed ahead", "protocol", ("other than numbers", "str")),
    "none": (None, "protocol", "NoneType"),
    "dict": ({"q_i": 600.0, "q_w": 150.0}, "protocol", "dict"),
    "float": (600.0, "protocol", "float"),
    "nested": ([[600.0], [150.0]], "protocol", "other than numbers"),
    "2d-ndarray": (np.array([[600.0], [150.0]]), "protocol", "other than numbers"),
    "0d-ndarray": (np.float64(600.0), "protocol", "other than numbers"),
    "words": (["600", "fast"], "protocol", "other than numbers"),
    "generator": ((v for v in (600.0, 150.0)), "protocol", "generator"),
}


@pytest.mark.parametrize("verb", ["shadow_step", "step"])
@pytest.mark.parametrize("kind", list(HOSTILE_ANSWERS))
def test_malformed_move_is_a_verdict_not_an_exception(verb, kind):
    answer, verdict, reason = HOSTILE_ANSWERS[kind]
    move, res = ask(InProcessSession("hostile", Returning(answer), 2), verb)
    assert move is None and res.shadow_u is None
    assert res.verdict == verdict, res
    assert isinstance(res.detail, str) and verb in res.detail, res.detail
    reasons = (reason,) if isinstance(reason, str) else reason
    assert any(r in res.detail for r in reasons), res.detail


@pytest.mark.parametrize("kind", list(HOSTILE_ANSWERS))
def test_check_move_gives_the_verdict(kind):
    answer, verdict, reason = HOSTILE_ANSWERS[kind]
    move, got, detail = check_move(answer, 2, "step")
    assert move is None and got == verdict
    reasons = (reason,) if isinstance(reason, str) else reason
    assert "step" in detail and any(r in detail for r in reasons), detail


def test_a_shadow_verdict_is_reported_with_the_real_move_alongside():
    """A bad shadow move makes the tick a verdict even when the real step was fine."""
    class BadShadow(Returning):
        info = _info("bad-shadow")

        def shadow_step(self, obs):
            return [math.nan, 150.0]

    s = InProcessSession("bad-shadow", BadShadow([600.0, 150.0]), 2)
    s.submit(Tick(k=0, shadow=OBS, real=OBS, mode="step"), BUDGET)
    res = s.collect()
    assert res.verdict == "non-finite" and res.shadow_u is None
    assert "shadow_step" in res.detail


def test_every_verb_that_raises_is_a_crash_verdict():
    s = InProcessSession("raises", RaisesEverywhere, 2)
    for verb, exc, text in [("shadow_step", "RuntimeError", "shadow boom"),
                            ("step", "ZeroDivisionError", "step boom"),
                            ("observe", "KeyError", "observe boom"),
                            ("handover", "ValueError", "handover boom")]:
        move, res = ask(s, verb)
        assert move is None, verb
        assert res.verdict == "crash", verb
        assert f"{verb} raised {exc}" in res.detail and text in res.detail, res.detail
    fault = s.constraints(UPDATE, BUDGET)
    assert isinstance(fault, str)
    assert "constraints" in fault and "MemoryError" in fault and "constraints boom" in fault


def test_both_verbs_that_raise_in_one_tick_are_both_reported():
    s = InProcessSession("raises", RaisesEverywhere, 2)
    s.submit(Tick(k=0, shadow=OBS, real=OBS, mode="step"), BUDGET)
    res = s.collect()
    assert res.verdict == "crash" and res.shadow_u is None and res.u is None
    assert "shadow boom" in res.detail and "step boom" in res.detail


def test_optional_verbs_default_to_no_fault():
    s = InProcessSession("quiet", Returning([600.0, 150.0]), 2)
    for verb in ("observe", "handover"):
        _, res = ask(s, verb)
        assert res.verdict is None and res.detail == "", verb
    assert s.constraints(UPDATE, BUDGET) is None


# -- answers that slip through or break the guard -----------------------------------------------
class _RaisingFloat:
    """A 'number' whose conversion raises something other than TypeError/ValueError."""

    def __float__(self) -> float:
        raise RuntimeError("no float for you")


class _RaisingToList:
    def tolist(self):
        raise RuntimeError("tolist exploded")


class _RaisingIter(list):
    def __iter__(self):
        raise RuntimeError("iteration exploded")


@pytest.mark.parametrize("answer", [[_RaisingFloat(), 150.0], _RaisingToList(),
                                    _RaisingIter([600.0, 150.0])],
                         ids=["float-raises", "tolist-raises", "iter-raises"])
def test_answer_whose_conversion_raises_is_a_protocol_verdict(answer):
    move, res = ask(InProcessSession("sly", Returning(answer), 2), "step")
    assert move is None and res.verdict == "protocol" and "step" in res.detail


@pytest.mark.parametrize("answer", ["12", b"12", bytearray(b"\x01\x02")],
                         ids=["str", "bytes", "bytearray"])
def test_text_or_bytes_of_the_right_length_is_a_protocol_verdict(answer):
    move, res = ask(InProcessSession("texty", Returning(answer), 2), "step")
    assert move is None and res.verdict == "protocol"
    assert type(answer).__name__ in res.detail


class _RaisingGetattr:
    """Any attribute lookup (``tolist`` included) raises something other than AttributeError."""

    def __getattr__(self, name):
        raise RuntimeError(f"no {name} for you")


def test_answer_whose_attribute_lookup_raises_is_a_protocol_verdict():
    assert check_move(_RaisingGetattr(), 2, "step")[1] == "protocol"
    move, res = ask(InProcessSession("sly", Returning(_RaisingGetattr()), 2), "step")
    assert move is None and res.verdict == "protocol"


class _Unprintable(Exception):
    def __str__(self) -> str:
        raise RuntimeError("no message for you")


class RaisesUnprintable(NoInfo):
    info = _info("unprintable")

    def step(self, obs):
        raise _Unprintable


def test_exception_whose_message_raises_is_a_crash_verdict():
    move, res = ask(InProcessSession("unprintable", RaisesUnprintable, 2), "step")
    assert move is None and res.verdict == "crash" and "_Unprintable" in res.detail
