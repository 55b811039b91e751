"""Vendor sessions: every verb guarded, every failure of a controller turned into a fault string.

The hostile controllers below are written the way a careless or malicious vendor might: each
subclasses :class:`cloudapc.protocol.Controller` with a ``ControllerInfo`` class attribute.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cloudapc.market import Session, SessionError
from cloudapc.model import SURGE_TANK
from cloudapc.model.spec import plant_spec
from cloudapc.protocol import ConstraintsUpdate, Controller, ControllerInfo, Observation

SPEC = plant_spec(SURGE_TANK, [1e-3, 1.0])
OBS = Observation(k=0, t=0.0, y=(10.0, 1.4), r=(10.0, 1.4), u_prev=(600.0, 150.0))
UPDATE = ConstraintsUpdate(u_min=(300.0, 0.0), u_max=(1200.0, 750.0), du_max=(50.0, 50.0))


def _info(name: str, **kw) -> ControllerInfo:
    return ControllerInfo(name=name, version="0.0.1", vendor="Hostile Ltd", **kw)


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


# -- construction and init ----------------------------------------------------------------------
def test_good_session_exposes_the_info():
    s = Session("vendor-x", Returning([600.0, 150.0]), 2)
    assert s.info is Returning.info
    s.init(SPEC)
    assert s.controller.spec is SPEC


def test_controller_without_info_is_refused():
    with pytest.raises(SessionError, match="no-info"):
        Session("no-info", NoInfo(), 2)


def test_info_of_the_wrong_type_is_refused():
    with pytest.raises(SessionError, match="ControllerInfo"):
        Session("dict-info", InfoNotControllerInfo(), 2)


def test_info_on_the_instance_only_is_refused():
    c = NoInfo()
    c.info = _info("instance")  # type: ignore[misc]
    with pytest.raises(SessionError):
        Session("instance", c, 2)


def test_other_major_protocol_version_is_refused():
    with pytest.raises(SessionError) as err:
        Session("future", FutureProtocol(), 2)
    assert "future" in str(err.value) and "2.0" in str(err.value)


def test_same_major_protocol_version_is_accepted():
    assert Session("minor", MinorProtocol(), 2).info.protocol_version == "1.7"


def test_init_that_raises_is_a_session_error_naming_the_controller():
    s = Session("init-raises", InitRaises(), 2)
    with pytest.raises(SessionError) as err:
        s.init(SPEC)
    msg = str(err.value)
    assert "init-raises" in msg and "NotImplementedError" in msg and "pumps" in msg


# -- moves: accepted ----------------------------------------------------------------------------
@pytest.mark.parametrize("answer", [[600.0, 150.0], (600, 150), np.array([600.0, 150.0]),
                                    np.array([600, 150], dtype=np.int32)],
                         ids=["list", "tuple-of-int", "ndarray", "int-ndarray"])
@pytest.mark.parametrize("verb", ["shadow_step", "step"])
def test_well_formed_moves_are_accepted_as_floats(verb, answer):
    s = Session("ok", Returning(answer), 2)
    move, fault = getattr(s, verb)(OBS)
    assert fault is None
    assert move == [600.0, 150.0] and all(type(v) is float for v in move)


def test_a_move_out_of_bounds_is_not_a_session_fault():
    """Bounds and rate limits are the safety layer's business (clamped, counted as violations),
    not a malformed answer."""
    move, fault = Session("far", Returning([5000.0, -10.0]), 2).step(OBS)
    assert fault is None and move == [5000.0, -10.0]


# -- moves: faults ------------------------------------------------------------------------------
HOSTILE_ANSWERS = {
    "nan": ([float("nan"), 150.0], "non-finite"),
    "inf": ([600.0, math.inf], "non-finite"),
    "nan-ndarray": (np.array([600.0, np.nan]), "non-finite"),
    "too-short": ([600.0], "1 values"),
    "too-long": ([600.0, 150.0, 0.0], "3 values"),
    "empty": ([], "0 values"),
    "string": ("full speed ahead", ("other than numbers", "str")),
    "none": (None, "NoneType"),
    "dict": ({"q_i": 600.0, "q_w": 150.0}, "dict"),
    "float": (600.0, "float"),
    "nested": ([[600.0], [150.0]], "other than numbers"),
    "2d-ndarray": (np.array([[600.0], [150.0]]), "other than numbers"),
    "0d-ndarray": (np.float64(600.0), "other than numbers"),
    "words": (["600", "fast"], "other than numbers"),
    "generator": ((v for v in (600.0, 150.0)), "generator"),
}


@pytest.mark.parametrize("verb", ["shadow_step", "step"])
@pytest.mark.parametrize("kind", list(HOSTILE_ANSWERS))
def test_malformed_move_is_a_fault_not_an_exception(verb, kind):
    answer, reason = HOSTILE_ANSWERS[kind]
    move, fault = getattr(Session("hostile", Returning(answer), 2), verb)(OBS)
    assert move is None
    assert isinstance(fault, str) and verb in fault, fault
    reasons = (reason,) if isinstance(reason, str) else reason
    assert any(r in fault for r in reasons), fault


def test_every_verb_that_raises_returns_a_fault_string():
    s = Session("raises", RaisesEverywhere(), 2)
    for verb, arg, exc, text in [("shadow_step", OBS, "RuntimeError", "shadow boom"),
                                 ("step", OBS, "ZeroDivisionError", "step boom"),
                                 ("observe", OBS, "KeyError", "observe boom"),
                                 ("handover", OBS, "ValueError", "handover boom"),
                                 ("constraints", UPDATE, "MemoryError", "constraints boom")]:
        out = getattr(s, verb)(arg)
        fault = out[1] if verb in ("shadow_step", "step") else out
        if verb in ("shadow_step", "step"):
            assert out[0] is None
        assert isinstance(fault, str), verb
        assert verb in fault and exc in fault and text in fault, fault


def test_optional_verbs_default_to_no_fault():
    s = Session("quiet", Returning([600.0, 150.0]), 2)
    assert s.observe(OBS) is None
    assert s.handover(OBS) is None
    assert s.constraints(UPDATE) is None


# -- answers that slip through or break the guard (bugs) ----------------------------------------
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
def test_answer_whose_conversion_raises_is_a_fault(answer):
    move, fault = Session("sly", Returning(answer), 2).step(OBS)
    assert move is None and isinstance(fault, str)


@pytest.mark.parametrize("answer", ["12", b"12", bytearray(b"\x01\x02")],
                         ids=["str", "bytes", "bytearray"])
def test_text_or_bytes_of_the_right_length_is_a_fault(answer):
    move, fault = Session("texty", Returning(answer), 2).step(OBS)
    assert move is None and isinstance(fault, str)
