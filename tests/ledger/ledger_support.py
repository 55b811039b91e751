"""Shared by the ledger's end-to-end tests (durability, tamper, files): the real
``cloudapc-market`` run as a subprocess, scenarios cut to length, and raw read-only looks at a
ledger file that do not go through the code under test."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "tests" / "data" / "short.toml"
#: the controllers every test run admits (the local PI and the three signed reference vendors)
ADMITTED = {"local-pi", "inverse", "lmpc", "nmpc"}


def env() -> dict[str, str]:
    """The CLI's environment: wide, plain output so a message is never wrapped or coloured."""
    return {**os.environ, "COLUMNS": "500", "NO_COLOR": "1", "TERM": "dumb"}


def argv(*args: object) -> list[str]:
    return [sys.executable, "-m", "cloudapc.cli", *(str(a) for a in args)]


#: a quick platform run: no runs alone, plugins in process (the sandbox is tested elsewhere)
COMPETE = ("compete", "--scenario", SHORT, "--no-alone", "--in-process")


def compete_args(ledger: Path, scenario: Path = SHORT) -> list[object]:
    """``COMPETE`` of ``scenario``, recorded in ``ledger``."""
    return ["compete", "--scenario", scenario, "--no-alone", "--in-process", "--ledger", ledger]


def cli(*args: object, timeout: float = 180) -> subprocess.CompletedProcess[str]:
    """``cloudapc-market ARGS`` in a fresh process."""
    return subprocess.run(argv(*args), cwd=ROOT, env=env(), capture_output=True, text=True,
                          timeout=timeout)


def cli_many(commands: Sequence[Sequence[object]], timeout: float = 180
             ) -> list[subprocess.CompletedProcess[str]]:
    """Several ``cloudapc-market`` commands at once (each its own process), in order."""
    procs = [subprocess.Popen(argv(*c), cwd=ROOT, env=env(), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for c in commands]
    out = []
    try:
        for c, p in zip(commands, procs, strict=True):
            stdout, stderr = p.communicate(timeout=timeout)
            out.append(subprocess.CompletedProcess(argv(*c), p.returncode, stdout, stderr))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    return out


def scenario(folder: Path, duration_h: float, horizon_h: float) -> Path:
    """``short.toml`` stretched to ``duration_h`` in horizons of ``horizon_h``."""
    text = SHORT.read_text(encoding="utf-8")
    assert "duration_h = 1.0" in text and "horizon_h = 0.5" in text
    text = (text.replace("duration_h = 1.0", f"duration_h = {duration_h}")
            .replace("horizon_h = 0.5", f"horizon_h = {horizon_h}"))
    path = folder / f"scenario-{duration_h:g}h-{horizon_h:g}.toml"
    path.write_text(text, encoding="utf-8")
    return path


def flat(text: str) -> str:
    """``text`` with every run of white space made one space (undoes any line wrapping)."""
    return " ".join(text.split())


def error_line(proc: subprocess.CompletedProcess[str]) -> str:
    """The one line an expected failure prints; asserts exit status 2 and nothing else."""
    what = f"{proc.args[3:]}\nstdout: {proc.stdout[-2000:]}\nstderr: {proc.stderr[-3000:]}"
    assert "Traceback" not in proc.stderr, what
    assert proc.returncode == 2, what
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, what
    assert lines[0].startswith("cloudapc-market: error: "), what
    return lines[0]


def readonly(path: Path) -> sqlite3.Connection:
    """A plain read-only connection (never creates or changes the file)."""
    conn = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True, timeout=30)
    conn.row_factory = sqlite3.Row
    return conn


def snapshot(path: Path) -> dict[str, bytes]:
    """The bytes of ``path`` and of its write-ahead log when that holds anything: equal
    snapshots mean the file was left exactly as it was. (An empty -wal and the -shm index are
    SQLite's scratch files, left behind when a reader closes last; they hold no data.)"""
    out = {}
    for name in (path.name, f"{path.name}-wal"):
        p = path.parent / name
        if p.is_file() and (name == path.name or p.stat().st_size):
            out[name] = p.read_bytes()
    return out
