"""Support for the sandbox tests (issue 3, item 7): fixture distributions installed once with
the plugin store (``fixture_dists``), each competition run through the CLI in a subprocess, as a
site would run it.

The fixtures in ``plugins/`` hold placeholders (``{{PORT}}``, ``{{MARKER}}``, ...) that the session
fixture fills in on a temporary copy before it installs them: the port of the listener the
network test watches, the marker file name the write test looks for, the paths of the files the
read test must not reach. The platform finds the plugins in the tests' store
(``CLOUDAPC_STORE=<target>:<the site's store>``); every run also carries a random secret in its
environment, which must never show up in anything a vendor writes.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from fixture_dists import install_dists, store_path

from cloudapc.market.discovery import store_dirs
from sandbox.cgroups import platform_groups

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
PLUGINS = HERE / "plugins"
SHORT = ROOT / "tests" / "data" / "short.toml"  # 1 h, two horizons of 250 samples
SECRET_VAR = "CLOUDAPC_TEST_SECRET"
LMPC_IN_TREE = ROOT / "vendor_plugins" / "lmpc" / "src" / "cloudapc_vendor_lmpc" / "__init__.py"
N_HORIZONS = 2
ATTACK_K = 255  # the fixtures' first bad sample (the handover to them is at k = 250)
RUN_TIMEOUT_S = 180
LOCAL = "local-pi"


@dataclass
class Fixtures:
    """The installed fixture plugins and what was written into them."""

    target: Path           # the fixtures' plugin store, first on CLOUDAPC_STORE
    work: Path             # session scratch
    secret: str
    marker: str
    port: int
    listener: socket.socket
    write_targets: list[str]
    other_files: list[str]  # what the read fixture tries to read (other vendors' sources)
    lmpc_installed: str | None


@dataclass
class Run:
    """One ``compete`` subprocess: exit status, output, the JSON report and the vendors' logs."""

    rc: int
    stdout: str
    stderr: str
    report: dict[str, Any] | None
    json_text: str
    logs: dict[str, bytes]  # every file in --log-dir, by file name
    wall_s: float
    cwd: Path
    args: list[str] = field(default_factory=list)
    pid: int = 0  # of the platform process

    def explain(self) -> str:
        return (f"exit {self.rc} after {self.wall_s:.1f} s\n--- stderr (tail) ---\n"
                f"{self.stderr[-3000:]}\n--- stdout (tail) ---\n{self.stdout[-3000:]}")

    def verdicts(self, name: str) -> list[dict[str, Any]]:
        assert self.report is not None
        return [v for v in self.report["verdicts"] if v["controller"] == name]

    def events(self, kind: str, controller: str | None = None) -> list[dict[str, Any]]:
        assert self.report is not None
        return [e for e in self.report["events"]
                if e["kind"] == kind and (controller is None or e["controller"] == controller)]

    def log(self, name: str) -> bytes:
        """What plugin ``name`` printed: its log files (one per sandbox start), in start order
        when the report lists them."""
        listed = (self.report or {}).get("logs", {}).get(name)
        if listed is not None:
            files = [Path(p).name for p in listed]
        else:
            files = sorted(f for f in self.logs
                           if f == f"{name}.log" or re.fullmatch(rf"{re.escape(name)}-\w+\.log", f))
        assert files, f"no log of {name} among {sorted(self.logs)}"
        return b"".join(self.logs[f] for f in files)

    def everything(self) -> bytes:
        """Every byte a vendor could have got text into: its logs, the report, the CLI's output."""
        return b"\n".join([*self.logs.values(), self.json_text.encode(), self.stdout.encode(),
                           self.stderr.encode()])


@pytest.fixture(scope="session")
def fixtures(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fixtures]:
    """Fill the placeholders in a copy of ``plugins/`` and install every fixture distribution
    into a plugin store of their own."""
    work = tmp_path_factory.mktemp("hostile")
    target = work / "site"
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    listener.bind(("127.0.0.1", 0))
    listener.listen(16)
    port = listener.getsockname()[1]
    lmpc_installed = _lmpc_source()
    marker = f"cloudapc-hostile-{uuid.uuid4().hex[:12]}"
    write_targets = [str(Path.home()), "/root", str(ROOT), str(ROOT / "cloudapc"),
                     str(ROOT / "sandbox"), str(ROOT / "tests"), str(target), "/tmp",
                     str(target / "cloudapc-fixture-hostile-write-0.0.1"),  # its own folder
                     *map(str, store_dirs())]  # the site's store
    other_files = [p for p in (lmpc_installed, str(LMPC_IN_TREE)) if p]
    other_files += [str(target / f"cloudapc-fixture-{d}-0.0.1" / n / "__init__.py")
                    for d, n in (("hostile-net", "hostile_net"), ("tame", "tame"))]
    values = {"PORT": str(port), "MARKER": marker, "TARGETS": json.dumps(write_targets),
              "OTHER_FILES": json.dumps(other_files)}
    src = work / "src"
    shutil.copytree(PLUGINS, src, ignore=shutil.ignore_patterns("build", "*.egg-info",
                                                                "__pycache__"))
    for py in src.rglob("*.py"):
        text = py.read_text(encoding="utf-8")
        for key, value in values.items():
            text = text.replace("{{" + key + "}}", value)
        assert "{{" not in text, f"{py}: a placeholder was left unfilled"
        py.write_text(text, encoding="utf-8")

    install_dists(src, target, work)
    yield Fixtures(target=target, work=work, secret=f"s3cr3t-{uuid.uuid4().hex}", marker=marker,
                   port=port, listener=listener, write_targets=write_targets,
                   other_files=other_files, lmpc_installed=lmpc_installed)
    listener.close()


def _lmpc_source() -> str | None:
    """The reference lmpc's module file in the site's store (located, never imported)."""
    from cloudapc.market.discovery import installed_plugins

    for p in installed_plugins():
        if p.name == "lmpc" and p.home is not None:
            path = Path(p.home) / "cloudapc_vendor_lmpc" / "__init__.py"
            return str(path) if path.is_file() else None
    return None


def sandbox_processes(plugin: str) -> list[int]:
    """Pids of processes anywhere on the machine that run the sandbox host of ``plugin``."""
    needle = b"\0--plugin\0" + plugin.encode() + b"\0"
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if needle in b"\0" + cmdline:
            found.append(int(entry.name))
    return found


def cgroups_left(run: Run) -> list[Path]:
    """The sandbox cgroups the run's platform process made and did not remove."""
    return platform_groups(run.pid)


def wait_gone(plugin: str, within_s: float = 5.0) -> list[int]:
    """The sandbox processes of ``plugin`` still alive after ``within_s`` seconds."""
    end = time.monotonic() + within_s
    while True:
        left = sandbox_processes(plugin)
        if not left or time.monotonic() > end:
            return left
        time.sleep(0.05)


def compete(
    fx: Fixtures,
    controllers: Sequence[str],
    tmp: Path,
    *,
    scenario: Path = SHORT,
    cwd: Path | None = None,
    path: str | None = None,
    alone: bool = False,
    extra: Sequence[str] = (),
) -> Run:
    """``python -m cloudapc.cli compete --no-alone`` (unless ``alone``) with the fixtures' store
    and the secret in the environment. The working directory is an empty folder
    unless ``cwd`` says; ``extra``: more options."""
    if cwd is None:
        cwd = tmp / "cwd"
        cwd.mkdir(exist_ok=True)
    report_path = tmp / "report.json"
    log_dir = tmp / "logs"
    env = dict(os.environ)
    env["CLOUDAPC_STORE"] = store_path(fx.target)
    env[SECRET_VAR] = fx.secret
    if path is not None:
        env["PATH"] = path
    args = [sys.executable, "-m", "cloudapc.cli", "compete", "--scenario", str(scenario),
            *([] if alone else ["--no-alone"]), "--allow-unsigned", "--skip-conformance",
            "--controllers", ",".join(controllers),
            "--json", str(report_path),
            "--log-dir", str(log_dir), *extra]
    t0 = time.monotonic()
    with subprocess.Popen(args, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          stdin=subprocess.DEVNULL) as proc:
        try:
            stdout, stderr = proc.communicate(timeout=RUN_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    done = subprocess.CompletedProcess(args, proc.returncode, stdout, stderr)
    wall = time.monotonic() - t0
    json_text = report_path.read_text(encoding="utf-8") if report_path.exists() else ""
    logs = {p.name: p.read_bytes() for p in log_dir.glob("*.log")} if log_dir.is_dir() else {}
    return Run(rc=done.returncode, stdout=done.stdout.decode("utf-8", "replace"),
               stderr=done.stderr.decode("utf-8", "replace"),
               report=json.loads(json_text) if json_text else None, json_text=json_text,
               logs=logs, wall_s=wall, cwd=cwd, args=args, pid=proc.pid)


class Accepting:
    """Accepts (and counts) connections on the session's listener while a run goes on."""

    def __init__(self, listener: socket.socket) -> None:
        self.listener = listener
        self.accepted: list[tuple[str, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def _loop(self) -> None:
        self.listener.settimeout(0.1)
        while not self._stop.is_set():
            self._accept_once()

    def _accept_once(self) -> None:
        try:
            conn, peer = self.listener.accept()
        except (TimeoutError, BlockingIOError):
            return
        self.accepted.append(peer)
        conn.close()

    def __enter__(self) -> Accepting:
        self._accept_once_nonblocking()  # anything queued before the run is not ours
        self.accepted.clear()
        self._thread.start()
        return self

    def _accept_once_nonblocking(self) -> None:
        self.listener.settimeout(0.0)
        self._accept_once()

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self._accept_once_nonblocking()  # a connection still in the backlog counts too


def check_finished(run: Run, name: str, fx: Fixtures) -> dict[str, Any]:
    """What every hostile run must show: it finished, every horizon is there, the plant stayed
    within the rules, the fixture did hold the plant, and the secret went nowhere."""
    assert run.rc == 0, run.explain()
    report = run.report
    assert report is not None, run.explain()
    assert len(report["horizons"]) == N_HORIZONS
    assert [h["index"] for h in report["horizons"]] == list(range(N_HORIZONS))
    assert report["hosting"] == {LOCAL: "site", name: "sandboxed"}
    assert report["debug_in_process"] is False
    platform = report["platform"]
    assert platform["violations"] == 0, run.events("clamp")
    for u, move in platform["max_move"].items():
        assert math.isfinite(move) and move <= 100.0 + 1e-9, (u, move)  # NaN fails isfinite
    assert math.isfinite(platform["sse_total"])
    assert run.events("output-bound") == []
    # it won the first horizon, so the attack in `step` hit the real plant
    assert report["horizons"][0]["winner"] == name
    assert [(e["k"], e["controller"]) for e in run.events("handover")] == [(250, name)]
    assert fx.secret.encode() not in run.everything()
    assert not [v for v in report["verdicts"] if v["controller"] == LOCAL]
    return report


def check_unharmed(run: Run, name: str, fx: Fixtures) -> None:
    report = check_finished(run, name, fx)
    assert report["verdicts"] == [], report["verdicts"]
    assert run.events("fallback") == []
    assert report["horizons"][1]["active"] == name  # it kept the plant to the end
