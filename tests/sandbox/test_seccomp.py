"""The seccomp program of sandbox/seccomp.py, run here by a small interpreter of the classic
BPF it is made of, on every architecture it is built for: each refused call fails with EPERM,
every other one (of the first 600 numbers) is allowed, a call through another architecture's
entry kills the process, and on x86_64 a call through the x32 ABI fails like a refused one. The
sandbox tests show it loaded for real (tests/sandbox/test_sandbox_host.py)."""

from __future__ import annotations

import errno
import struct

import pytest

from sandbox.seccomp import _ARCHES, REFUSED, SeccompUnavailable, program

ALLOW, KILL, EPERM = 0x7FFF0000, 0x80000000, 0x00050000 | errno.EPERM
AUDIT_ARCH_I386 = 0x40000003
X32 = 0x40000000


def run(prog: bytes, nr: int, arch: int) -> int:
    """What the program returns for a call ``nr`` made through architecture ``arch``."""
    ops = [struct.unpack("=HBBI", prog[i:i + 8]) for i in range(0, len(prog), 8)]
    pc, acc = 0, 0
    for _ in range(len(ops) + 1):  # a filter never loops: each op is met once at most
        code, jt, jf, k = ops[pc]
        if code == 0x20:      # ld [k]: nr at offset 0, arch at 4
            acc = {0: nr, 4: arch}[k]
            pc += 1
        elif code == 0x15:    # jeq #k
            pc += 1 + (jt if acc == k else jf)
        elif code == 0x35:    # jge #k
            pc += 1 + (jt if acc >= k else jf)
        elif code == 0x06:    # ret #k
            return k
        else:
            raise AssertionError(f"an op the filter should not hold: {code:#x}")
    raise AssertionError("the program ran past its end")


@pytest.mark.parametrize("machine", sorted(_ARCHES))
def test_every_refused_call_fails_and_every_other_is_allowed(machine: str) -> None:
    arch, numbers = _ARCHES[machine]
    prog = program(machine)
    refused = {numbers[name] for name in REFUSED}
    for nr in range(600):
        assert run(prog, nr, arch) == (EPERM if nr in refused else ALLOW), (machine, nr)
    assert run(prog, numbers["ptrace"], AUDIT_ARCH_I386) == KILL
    x32 = run(prog, X32 | 39, arch)
    assert x32 == (EPERM if machine == "x86_64" else ALLOW)


def test_an_architecture_without_a_filter_is_refused() -> None:
    with pytest.raises(SeccompUnavailable, match="no seccomp filter for the mips64"):
        program("mips64")
