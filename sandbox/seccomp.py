"""The seccomp filter every sandbox runs under: no process in it may trace another.

Inside its namespaces a sandbox's processes share one uid and hold no capability, and the
kernel lets such a process ``ptrace`` any other of the same uid in the same user namespace that
is dumpable, where no Yama policy says otherwise (this machine has none). Bubblewrap's own
PID 1 was one (it marks itself dumpable when it drops its privileges, and runs with none of the
sandbox's rlimits): the platform now starts the host as PID 1 (``--as-pid-1``), and this filter,
which bubblewrap installs just before it executes the sandbox's first program and which every
process after inherits and cannot remove, refuses the calls that trace another process, or read
or write its memory or take its files by number: ``ptrace``, ``process_vm_readv``,
``process_vm_writev`` and ``pidfd_getfd`` fail with EPERM. (``/proc/PID/mem`` of another process
of the same sandbox stays readable where the kernel's own access check allows it: every process
there is the same vendor's, under the same limits.)
A call made through another architecture's entry (the i386 ABI on x86_64) kills the process;
one through the x32 ABI fails like a refused call.

The program is classic BPF over ``struct seccomp_data`` (``nr`` at offset 0, ``arch`` at 4), in
the form bubblewrap's ``--seccomp FD`` reads: 8-byte ``struct sock_filter`` entries.
"""

from __future__ import annotations

import errno
import platform
import struct

_LD_W_ABS = 0x20        # BPF_LD | BPF_W | BPF_ABS
_JEQ_K = 0x15           # BPF_JMP | BPF_JEQ | BPF_K
_JGE_K = 0x35           # BPF_JMP | BPF_JGE | BPF_K
_RET_K = 0x06           # BPF_RET | BPF_K
_KILL_PROCESS = 0x80000000
_ERRNO = 0x00050000
_ALLOW = 0x7FFF0000
_X32_BIT = 0x40000000

#: AUDIT_ARCH_* and the numbers of the refused calls, by ``platform.machine()``
_ARCHES: dict[str, tuple[int, dict[str, int]]] = {
    "x86_64": (0xC000003E, {"ptrace": 101, "process_vm_readv": 310, "process_vm_writev": 311,
                            "pidfd_getfd": 438}),
    "aarch64": (0xC00000B7, {"ptrace": 117, "process_vm_readv": 270, "process_vm_writev": 271,
                             "pidfd_getfd": 438}),
    "riscv64": (0xC00000F3, {"ptrace": 117, "process_vm_readv": 270, "process_vm_writev": 271,
                             "pidfd_getfd": 438}),
}
REFUSED = ("ptrace", "process_vm_readv", "process_vm_writev", "pidfd_getfd")


class SeccompUnavailable(RuntimeError):
    """This machine's architecture has no filter here."""


def _op(code: int, k: int, jt: int = 0, jf: int = 0) -> bytes:
    return struct.pack("=HBBI", code, jt, jf, k)


def program(machine: str | None = None) -> bytes:
    """The filter for ``machine`` (default this one's)."""
    machine = machine or platform.machine()
    if machine not in _ARCHES:
        raise SeccompUnavailable(f"no seccomp filter for the {machine} architecture here, so a "
                                 f"sandbox's processes could trace each other: run vendors on "
                                 f"{', '.join(_ARCHES)}")
    arch, numbers = _ARCHES[machine]
    deny = [numbers[name] for name in REFUSED]
    ops = [_op(_LD_W_ABS, 4), _op(_JEQ_K, arch, jt=1), _op(_RET_K, _KILL_PROCESS),
           _op(_LD_W_ABS, 0)]
    if machine == "x86_64":  # the x32 ABI's numbers carry this bit: none is allowed
        ops.append(_op(_JGE_K, _X32_BIT, jt=len(deny) + 1))
    # each refused number jumps over the rest and the ALLOW to the ERRNO at the end
    for i, nr in enumerate(deny):
        ops.append(_op(_JEQ_K, nr, jt=len(deny) - i))
    ops += [_op(_RET_K, _ALLOW), _op(_RET_K, _ERRNO | errno.EPERM)]
    return b"".join(ops)
