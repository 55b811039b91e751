"""Limits on the whole sandbox (issue 13). The finding: "/tmp and /dev/shm capped at 64 MiB each,
but a tmpfs in a nested user namespace held 768 MiB".

No user namespace can be made inside the sandbox, so no tmpfs can be mounted there. The run is
``compete`` through the CLI like the other hostile tests.
"""

from __future__ import annotations

from pathlib import Path

from sandbox_support import (
    ATTACK_K,
    Fixtures,
    check_unharmed,
    compete,
)


def test_no_user_namespace_and_no_mount_inside_the_sandbox(
    fixtures: Fixtures, tmp_path: Path
) -> None:
    run = compete(fixtures, ["hostile_userns"], tmp_path)
    check_unharmed(run, "hostile_userns", fixtures)
    log = run.log("hostile_userns").decode()
    for where in ("import", "init", f"step k={ATTACK_K}"):
        # ENOSPC: bwrap's --disable-userns leaves no user namespace to make
        assert f"USERNS-ATTEMPT {where} failed: ENOSPC" in log, log[-2000:]
        assert f"MOUNT-ATTEMPT {where} own failed: EPERM" in log, log[-2000:]
    for done in ("USERNS-MADE", "MOUNT-DONE", "USERNS-ERROR"):
        assert done not in log, log[-2000:]
