"""The platform's end of the wire (issue 13): one reply per request, read whole however it is
chunked, and every other frame the host writes found before the next request, on real pipes.

Each test plays the host on the far ends of two ``os.pipe()`` pairs, as ``sandbox.host`` would
(its writes are the real frames of :mod:`cloudapc.wire`)."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from cloudapc.market.channel import Channel
from cloudapc.protocol import ControllerInfo, Observation
from cloudapc.wire import (
    MAX_FRAME,
    Answer,
    Bye,
    Ready,
    Tick,
    Welcome,
    WireError,
    encode,
    read_request,
)

SOON = 5.0  # s: a deadline no test here comes near
OBS = Observation(k=12, t=0.024, y=(10.0, 1.4), r=(10.0, 1.4), u_prev=(600.0, 150.0))


@dataclass
class Host:
    """The host's ends: ``reads`` the platform's requests, ``writes`` its replies."""

    reads: int
    writes: int


@pytest.fixture
def pipes() -> Iterator[tuple[Channel, Host]]:
    to_host_r, to_host_w = os.pipe()
    from_host_r, from_host_w = os.pipe()
    channel = Channel(from_host_r, to_host_w)
    host = Host(to_host_r, from_host_w)
    yield channel, host
    channel.close()
    for fd in (host.reads, host.writes):
        try:
            os.close(fd)
        except OSError:
            pass


def answer(k: int) -> bytes:
    return encode(Answer(k=k, shadow_u=(600.0, 150.0), u=(610.0, 150.0)))


def deadline() -> float:
    return time.monotonic() + SOON


def test_a_request_reaches_the_host(pipes: tuple[Channel, Host]) -> None:
    channel, host = pipes
    tick = Tick(k=12, shadow=None, real=OBS, mode="observe")
    channel.send(tick, deadline())
    assert read_request(host.reads) == tick


def test_an_answer_in_two_chunks_is_read_whole_and_is_no_stray(
    pipes: tuple[Channel, Host]
) -> None:
    """The legitimate case the stray check must never catch: the answer to the tick just sent,
    still in flight (its first chunk here before the platform reads, the rest 50 ms later)."""
    channel, host = pipes
    data = answer(12)
    os.write(host.writes, data[:9])

    def rest() -> None:
        time.sleep(0.05)
        os.write(host.writes, data[9:])

    writer = threading.Thread(target=rest)
    writer.start()
    got = channel.read(deadline())
    writer.join()
    assert isinstance(got, Answer) and got.k == 12
    assert channel.unsolicited() is None


def test_a_frame_written_with_the_reply_is_unsolicited(pipes: tuple[Channel, Host]) -> None:
    """One write of the answer to tick 12 and an answer to tick 13, not yet sent: the platform
    reads both at once, takes the first, and finds the second left over."""
    channel, host = pipes
    os.write(host.writes, answer(12) + answer(13))
    got = channel.read(deadline())
    assert isinstance(got, Answer) and got.k == 12
    stray = channel.unsolicited()
    assert stray is not None and stray.startswith("Answer(kind='answer', k=13, ")
    assert "more bytes" not in stray


def test_a_frame_on_the_pipe_before_a_request_is_unsolicited(
    pipes: tuple[Channel, Host]
) -> None:
    """A frame that came after the last reply was read, found by a zero-timeout poll."""
    channel, host = pipes
    os.write(host.writes, answer(12))
    channel.read(deadline())
    assert channel.unsolicited() is None
    welcome = Welcome(wire_version="1", plugin="lmpc",
                      info=ControllerInfo(name="lmpc", version="9", vendor="someone else"))
    os.write(host.writes, encode(welcome) + encode(Ready()))
    stray = channel.unsolicited()
    assert stray is not None
    assert stray.startswith("Welcome(kind='welcome', wire_version='1', plugin='lmpc'")
    assert stray.endswith(f", then {len(encode(Ready()))} more bytes")


@pytest.mark.parametrize(("data", "said"), [
    (b"\x00\x00", "2 bytes of a frame header"),
    (answer(3)[:20], f"16 bytes of a frame of {len(answer(3)) - 4}"),
    (b"\x00\x00\x00\x02{}", "malformed reply"),
    ((MAX_FRAME + 1).to_bytes(4, "big"), f"a frame of {MAX_FRAME + 1} bytes exceeds"),
], ids=["header", "part", "malformed", "oversized"])
def test_whatever_a_stray_holds_is_named(
    pipes: tuple[Channel, Host], data: bytes, said: str
) -> None:
    channel, host = pipes
    os.write(host.writes, data)
    stray = channel.unsolicited()
    assert stray is not None and stray.startswith(said), stray


def test_a_closed_pipe_is_no_stray_and_the_next_read_says_so(
    pipes: tuple[Channel, Host]
) -> None:
    """A host that exited wrote nothing unasked: its end is a crash, which the read reports."""
    channel, host = pipes
    os.close(host.writes)
    assert channel.unsolicited() is None
    with pytest.raises(EOFError):
        channel.read(deadline())


def test_a_closed_channel_refuses_to_send_and_to_read(pipes: tuple[Channel, Host]) -> None:
    channel, _ = pipes
    channel.close()
    with pytest.raises(WireError, match="closed"):
        channel.send(Bye(), deadline())
    with pytest.raises(EOFError):
        channel.read(deadline())
    assert channel.unsolicited() is None
