"""The platform's end of the wire: one reply per request, read whole however it is chunked,
on real pipes.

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
from cloudapc.protocol import Observation
from cloudapc.wire import (
    Answer,
    Bye,
    Tick,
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


def test_an_answer_in_two_chunks_is_read_whole(pipes: tuple[Channel, Host]) -> None:
    """The answer to the tick just sent, still in flight (its first chunk here before the
    platform reads, the rest 50 ms later)."""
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


def test_a_closed_pipe_is_the_end_of_the_channel(pipes: tuple[Channel, Host]) -> None:
    channel, host = pipes
    os.close(host.writes)
    with pytest.raises(EOFError):
        channel.read(deadline())


def test_a_closed_channel_refuses_to_send_and_to_read(pipes: tuple[Channel, Host]) -> None:
    channel, _ = pipes
    channel.close()
    with pytest.raises(WireError, match="closed"):
        channel.send(Bye(), deadline())
    with pytest.raises(EOFError):
        channel.read(deadline())
