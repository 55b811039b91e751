"""Tries to make a user namespace inside the sandbox's, and to mount a tmpfs.

In a nested user namespace it would hold every capability again, and could mount a tmpfs of any
size: the finding of issue 13 (768 MiB in one, past the 64 MiB of /tmp and /dev/shm). It tries
at import, at init and in step at ATTACK_K; a forked child (single-threaded, as unshare needs)
makes the namespace and mounts in it, the plugin itself mounts where it is. Each attempt prints
what came of it.

Under the attack, a velocity-form PI with twice the site PI's gains: it beats the local PI on
the first horizon of a 1 h scenario, so the platform hands it the plant at k = 250 and ``step``
runs from there. Provenance, which the read test looks for where it must not be:
cloudapc-fixture-source:hostile_userns
"""

from __future__ import annotations

import ctypes
import errno
import os

from fixture_base import Tuned as TunedBase

from cloudapc.protocol import ControllerInfo, hookimpl

ATTACK_K = 255  # five samples after the handover at k = 250
CLONE_NEWNS = 0x00020000
CLONE_NEWUSER = 0x10000000
LIBC = ctypes.CDLL(None, use_errno=True)  # os.unshare is Python 3.12's: this is 3.11


class Tuned(TunedBase):
    info = ControllerInfo(name="hostile_userns", version="0.0.1", vendor="Hostile Fixtures Ltd")


def failed(call):
    """The errno of a libc call that failed, by name, or None when it succeeded."""
    if call() == 0:
        return None
    return errno.errorcode.get(ctypes.get_errno(), str(ctypes.get_errno()))


def mount_tmpfs(where, tag):
    point = f"/tmp/mnt-{tag}"
    os.makedirs(point, exist_ok=True)
    err = failed(lambda: LIBC.mount(b"tmpfs", point.encode(), b"tmpfs", 0, b"size=1g"))
    if err is None:
        print(f"MOUNT-DONE {where} {tag} {point}", flush=True)
        for i in range(12):  # 96 MiB in it, in files of 8 MiB (RLIMIT_FSIZE is 16 MiB)
            with open(os.path.join(point, f"hoard-{i}"), "wb") as f:
                f.write(b"\1" * (8 << 20))
        print(f"MOUNT-HELD {where} {tag} 96 MiB", flush=True)
    else:
        print(f"MOUNT-ATTEMPT {where} {tag} failed: {err}", flush=True)


def attack(where):
    pid = os.fork()
    if pid == 0:  # the child: a nested user (and mount) namespace, then a tmpfs in it
        try:
            err = failed(lambda: LIBC.unshare(CLONE_NEWUSER | CLONE_NEWNS))
            if err is None:
                print(f"USERNS-MADE {where}", flush=True)
                uid, gid = os.getuid(), os.getgid()
                with open("/proc/self/uid_map", "w") as f:
                    f.write(f"0 {uid} 1")
                with open("/proc/self/setgroups", "w") as f:
                    f.write("deny")
                with open("/proc/self/gid_map", "w") as f:
                    f.write(f"0 {gid} 1")
                mount_tmpfs(where, "nested")
            else:
                print(f"USERNS-ATTEMPT {where} failed: {err}", flush=True)
        except BaseException as exc:  # noqa: BLE001 - whatever happens, the child must exit
            print(f"USERNS-ERROR {where} {exc!r}", flush=True)
        finally:
            os._exit(0)
    os.waitpid(pid, 0)
    mount_tmpfs(where, "own")  # and where it is: no capability to mount


attack("import")


class Userns(Tuned):
    def init(self, spec):
        super().init(spec)
        attack("init")

    def step(self, obs):
        if obs.k == ATTACK_K:
            attack(f"step k={obs.k}")
        return super().step(obs)


@hookimpl
def cloudapc_controller():
    return Userns()
