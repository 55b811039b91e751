"""What crosses the link between a site and the cloud, one message a sample each way
(docs/deployment.md). Every message names its sample ``k`` and carries a sequence number
``seq`` counting up from 1 on each connection in each direction: a message for another sample,
or one whose number is not above the last one taken (replayed, reordered), is refused.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, field_validator

Vector = tuple[float, ...]


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


def _finite(v: Vector | None) -> Vector | None:
    if v is not None and not all(math.isfinite(x) for x in v):
        raise ValueError("every value must be finite")
    return v


class Hello(_Message):
    """The site's first message on a connection: who it is (its certificate must say the
    same), the scenario it runs and the next sample it will report."""

    kind: Literal["hello"] = "hello"
    site: str = Field(min_length=1, max_length=200)
    scenario: str = Field(min_length=1, max_length=200)
    k: int = Field(ge=0)


class Report(_Message):
    """The site's reading of sample ``k``: the checked outputs (the site's stand-in where a
    sensor is faulty), which signals are faulty, the input applied over the last sample and the
    measured disturbance (None where none is measured)."""

    kind: Literal["report"] = "report"
    seq: int = Field(ge=1)
    k: int = Field(ge=0)
    y: Vector
    faulty: tuple[str, ...] = ()
    u_prev: Vector
    d: Vector | None = None

    _check = field_validator("y", "u_prev", "d")(_finite)


class Move(_Message):
    """The cloud's answer for sample ``k``: the controller it wants in control and, for a
    vendor, its move (None: the site's local PI is to keep or take the plant)."""

    kind: Literal["move"] = "move"
    seq: int = Field(ge=1)
    k: int = Field(ge=0)
    controller: str = Field(min_length=1, max_length=200)
    u: Vector | None = None

    _check = field_validator("u")(_finite)


Message = Annotated[Hello | Report | Move, Field(discriminator="kind")]
_ADAPTER: TypeAdapter[Hello | Report | Move] = TypeAdapter(Message)


class Refused(ValueError):
    """A message that is not taken; the text is the logged reason."""


def parse(raw: str | bytes) -> Hello | Report | Move:
    """One message from its JSON text; :class:`Refused` for anything else (garbage)."""
    try:
        return _ADAPTER.validate_json(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "message"
        raise Refused(f"garbage: {where}: {first['msg']}"[:300]) from None


class Numbering:
    """The sequence numbers of one connection: those sent, and the last one taken."""

    def __init__(self) -> None:
        self.sent = 0
        self.seen = 0

    def next(self) -> int:
        self.sent += 1
        return self.sent

    def accept(self, seq: int) -> None:
        """``seq`` must be above every one taken before (a gap is messages lost or refused);
        Refused otherwise, as a replay (and the count does not move)."""
        if seq <= self.seen:
            raise Refused(f"sequence number {seq}, {self.seen} was taken already (replayed "
                          f"or reordered)")
        self.seen = seq
