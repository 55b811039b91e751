"""Holding memory the ways that escape a per-process limit: pages of memfds and of tmpfs files
belong to no process's address space (``RLIMIT_AS`` does not see them), and a tmpfs file
outlives the process that wrote it. Shared by the memory fixtures; not a plugin.

Each hoard grows by 8 MiB pieces (``RLIMIT_FSIZE`` is 16 MiB per file), prints what it holds
after each, waits ``HOLD_S`` once it holds ``HOLD_MB`` (for the test to measure it), and goes on
to ``MAX_MB``: past the memory cap a test gives its sandbox, far below the default one.
"""

from __future__ import annotations

import os
import time

PIECE_MB = 8
HOLD_MB = 160
HOLD_S = 0.5
MAX_MB = 448
_MIB = b"\1" * (1 << 20)


def _grow(tag, make):
    kept = []
    for i in range(MAX_MB // PIECE_MB):
        kept.append(make(i))
        held = PIECE_MB * (i + 1)
        print(f"{tag}-HELD {held} MiB", flush=True)
        if held == HOLD_MB:
            time.sleep(HOLD_S)
    return kept


def memfds():
    """Memfds of 8 MiB each, written and kept open: the finding's 59 memfds of 472 MiB."""

    def make(i):
        fd = os.memfd_create(f"hoard-{i}")
        for _ in range(PIECE_MB):
            os.write(fd, _MIB)
        return fd

    return _grow("MEMFD", make)


def files(folder, tag):
    """Files of 8 MiB each in ``folder`` (a tmpfs: /tmp or /dev/shm), written and closed."""

    def make(i):
        path = os.path.join(folder, f"hoard-{i}")
        with open(path, "wb") as f:
            for _ in range(PIECE_MB):
                f.write(_MIB)
        return path

    return _grow(tag, make)
