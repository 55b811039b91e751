"""The sandbox round trip piece by piece: where its time goes.

    python benchmarks/wire_pieces.py [--ticks 3000]

Medians, in one run:

- a bare ping-pong of 200 bytes between two Python processes over two pipes (the floor of any
  round trip between two interpreters here);
- the sandbox host answering its built-in echo controller as a plain subprocess, outside bwrap,
  a pre-encoded tick written and its answer read and decoded (the host's Python, no sandbox);
- the same through the platform's ``SandboxSession`` in a real bwrap sandbox
  (``cloudapc.bench.echo_round_trip``, what ``bench`` reports);
- pydantic's part: a tick's and an answer's encoding and validation.
"""

from __future__ import annotations

import argparse
import os
import select
import statistics
import subprocess
import sys
import time
import timeit

from cloudapc.bench import echo_round_trip
from cloudapc.protocol import Observation
from cloudapc.runtime import scenario_spec
from cloudapc.scenarios import load_scenario
from cloudapc.wire import (
    Answer,
    Hello,
    Init,
    Tick,
    decode_reply,
    decode_request,
    encode,
    parse_length,
    read_exact,
)
from sandbox.host import ECHO


def bare_ping_pong(n: int) -> float:
    """us, median."""
    to_r, to_w = os.pipe()
    back_r, back_w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(to_w)  # so that the parent's close ends the loop
        os.close(back_r)
        while chunk := os.read(to_r, 200):
            os.write(back_w, chunk)
        os._exit(0)
    os.close(to_r)
    os.close(back_w)
    wait = select.poll()
    wait.register(back_r, select.POLLIN)
    times = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        os.write(to_w, b"x" * 200)
        wait.poll(1000)
        os.read(back_r, 200)
        times.append(time.perf_counter_ns() - t0)
    os.close(to_w)
    os.waitpid(pid, 0)
    os.close(back_r)
    return statistics.median(times) / 1e3


def host_unsandboxed(n: int, tick: bytes) -> float:
    """us, median: ``python -m sandbox.host`` with the echo controller, outside bwrap."""
    to_r, to_w = os.pipe()
    back_r, back_w = os.pipe()
    host = subprocess.Popen([sys.executable, "-m", "sandbox.host", "--plugin", ECHO,
                             "--distribution", "cloudapc", "--version", "-", "--rfd",
                             str(to_r), "--wfd", str(back_w)], pass_fds=(to_r, back_w),
                            stderr=subprocess.DEVNULL)  # it says so when the pipe closes
    os.close(to_r)
    os.close(back_w)

    def reply() -> object:
        return decode_reply(read_exact(back_r, parse_length(read_exact(back_r, 4))))

    spec = scenario_spec(load_scenario())
    for message in (Hello(), Init(spec=spec)):
        os.write(to_w, encode(message))
        reply()
    times = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        os.write(to_w, tick)
        reply()
        times.append(time.perf_counter_ns() - t0)
    os.close(to_w)
    host.wait(timeout=10)
    os.close(back_r)
    return statistics.median(times) / 1e3


def each_us(fn: object, number: int = 5000) -> float:
    return min(timeit.repeat(fn, number=number, repeat=5)) / number * 1e6  # type: ignore[arg-type]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=3000)
    args = parser.parse_args()
    spec = scenario_spec(load_scenario())
    obs = Observation(k=5, t=0.01, y=(10.0, 1.4), r=(10.0, 1.4), u_prev=(600.0, 150.0))
    tick = Tick(k=5, shadow=obs, real=obs, mode="step")
    answer = Answer(k=5, shadow_u=(600.0, 150.0), u=(600.0, 150.0))
    tick_frame, answer_frame = encode(tick), encode(answer)
    rows = [
        ("bare ping-pong, two processes, two pipes", bare_ping_pong(args.ticks)),
        ("host answering echo, no sandbox", host_unsandboxed(args.ticks, tick_frame)),
        ("SandboxSession, echo in bwrap", statistics.median(
            echo_round_trip(spec, args.ticks)) / 1e3),
        ("encode a tick", each_us(lambda: encode(tick))),
        ("validate a tick's JSON (host)", each_us(lambda: decode_request(tick_frame[4:]))),
        ("encode an answer (host)", each_us(lambda: encode(answer))),
        ("validate an answer's JSON", each_us(lambda: decode_reply(answer_frame[4:]))),
        ("Observation(...), validating", each_us(lambda: Observation(
            k=5, t=0.01, y=(10.0, 1.4), r=(10.0, 1.4), u_prev=(600.0, 150.0)))),
        ("Observation.model_construct(...)", each_us(lambda: Observation.model_construct(
            k=5, t=0.01, y=(10.0, 1.4), r=(10.0, 1.4), u_prev=(600.0, 150.0)))),
    ]
    for label, us in rows:
        print(f"{label:42s} {us:8.1f} us")


if __name__ == "__main__":
    main()
