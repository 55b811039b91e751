"""The wire protocol between the platform and a sandbox host: framed, strict, versioned.

Each frame is a 4-byte big-endian length and that many bytes of JSON, on dedicated pipes (never
stdout or stderr, which carry the vendor's prints to the run's log). Every message is a strict
pydantic model; a frame over :data:`MAX_FRAME` bytes, malformed JSON or an unknown field is a
protocol error. One round trip per sample: a :class:`Tick` carries the shadow observation and
the real one together; the :class:`Answer` the shadow move and, when active, the real move.
"""

from __future__ import annotations

import os
import struct
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from cloudapc.protocol import ConstraintsUpdate, ControllerInfo, Observation, PlantSpec, Vector

WIRE_VERSION = "1"
MAX_FRAME = 1 << 20  # 1 MiB: a plant spec is ~5 kB, a tick ~300 B
_HEADER = struct.Struct(">I")

Mode = Literal["observe", "step", "handover"]


class WireError(Exception):
    """The peer broke the wire protocol (or the pipe closed); the message says how."""


class _Wire(BaseModel):
    # non-finite floats travel as NaN/Infinity, so that the platform can tell a non-finite move
    # from a malformed one
    model_config = ConfigDict(extra="forbid", frozen=True, ser_json_inf_nan="constants")


# -- platform to host ---------------------------------------------------------------------
class Hello(_Wire):
    kind: Literal["hello"] = "hello"
    wire_version: str = WIRE_VERSION


class Init(_Wire):
    kind: Literal["init"] = "init"
    spec: PlantSpec


class Tick(_Wire):
    """One sample: ``shadow`` for the vendor's shadow loop (None when it runs no shadow);
    ``real`` for the real plant, which the controller observes, or steps on (after a handover
    when ``mode`` says so)."""

    kind: Literal["tick"] = "tick"
    k: int
    shadow: Observation | None
    real: Observation
    mode: Mode


class Constraints(_Wire):
    kind: Literal["constraints"] = "constraints"
    update: ConstraintsUpdate


class Bye(_Wire):
    kind: Literal["bye"] = "bye"


# -- the oracle's copy (simulation only, docs/oracle.md) ----------------------------------
class Park(_Wire):
    """Keep a copy of the controller as it is now (the host forks), replacing any kept
    before; the host answers ``Ready`` once it has one, or a ``Failure``."""

    kind: Literal["park"] = "park"


class Unpark(_Wire):
    """Hand the wire to the copy kept at the last ``Park``: it answers ``Ready``, then every
    tick and constraints update, until ``Resume``."""

    kind: Literal["unpark"] = "unpark"


class Resume(_Wire):
    """End the copy; the host (the live controller, untouched) answers ``Ready``."""

    kind: Literal["resume"] = "resume"


RequestMessage = Hello | Init | Tick | Constraints | Bye | Park | Unpark | Resume
Request = Annotated[RequestMessage, Field(discriminator="kind")]


# -- host to platform ---------------------------------------------------------------------
class Welcome(_Wire):
    kind: Literal["welcome"] = "welcome"
    wire_version: str
    plugin: str
    info: ControllerInfo


class Ready(_Wire):
    kind: Literal["ready"] = "ready"


class Answer(_Wire):
    """The reply to a :class:`Tick`. ``error`` names a verb that raised, with its message."""

    kind: Literal["answer"] = "answer"
    k: int
    shadow_u: Vector | None = None
    u: Vector | None = None
    error: str | None = None


class Failure(_Wire):
    """The host could not do what was asked (load the plugin, accept the spec)."""

    kind: Literal["failure"] = "failure"
    message: str


Reply = Annotated[Welcome | Ready | Answer | Failure, Field(discriminator="kind")]

_requests: TypeAdapter[RequestMessage] = TypeAdapter(Request)
_replies: TypeAdapter[Welcome | Ready | Answer | Failure] = TypeAdapter(Reply)


def encode(message: BaseModel) -> bytes:
    body = message.model_dump_json().encode()
    if len(body) > MAX_FRAME:
        raise WireError(f"a {message.__class__.__name__} of {len(body)} bytes exceeds the "
                        f"{MAX_FRAME}-byte frame cap")
    return _HEADER.pack(len(body)) + body


def write_frame(fd: int, message: BaseModel) -> None:
    data = encode(message)
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def read_exact(fd: int, n: int) -> bytes:
    chunks = []
    while n:
        chunk = os.read(fd, n)
        if not chunk:
            raise WireError("the pipe closed")
        chunks.append(chunk)
        n -= len(chunk)
    return b"".join(chunks)


def parse_length(header: bytes) -> int:
    (n,) = _HEADER.unpack(header)
    if n > MAX_FRAME:
        raise WireError(f"a frame of {n} bytes exceeds the {MAX_FRAME}-byte cap")
    return int(n)


def decode_request(body: bytes) -> RequestMessage:
    try:
        return _requests.validate_json(body)
    except ValidationError as exc:
        raise WireError(f"malformed request: {exc.errors()[0]['msg']}") from None


def decode_reply(body: bytes) -> Welcome | Ready | Answer | Failure:
    try:
        return _replies.validate_json(body)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise WireError(f"malformed reply ({where}: {first['msg']})") from None


def read_request(fd: int) -> RequestMessage:
    return decode_request(read_exact(fd, parse_length(read_exact(fd, _HEADER.size))))
