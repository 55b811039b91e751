"""Real processes for the tests of the site and the cloud (issue 15): the plant server
(``plant serve``), the cloud (``serve``) and the site (``site``), each a ``cloudapc-market``
command of its own on 127.0.0.1, with keys made by the project's own functions."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from cloudapc.link.certs import CLOUD_NAME, issue, make_authority, site_name

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def command(*args: str) -> list[str]:
    return [sys.executable, "-m", "cloudapc.cli", *args]


def _started(proc: subprocess.Popen[str], what: str, timeout_s: float = 120.0) -> str:
    """The first line ``proc`` prints, once it serves; the test fails with its stderr if it
    stops first."""
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if "serving" not in line:
        proc.kill()
        _, err = proc.communicate(timeout=timeout_s)
        raise AssertionError(f"{what} did not start: {line!r} {err[-3000:]}")
    return line


def plant(*args: str, port: int | None = None) -> tuple[subprocess.Popen[str], str]:
    """``plant serve ARGS`` on ``port`` (default a free one), once it serves; its URL."""
    port = port or free_port()
    proc = subprocess.Popen(command("plant", "serve", "--port", str(port), *args), cwd=ROOT,
                            text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _started(proc, "plant serve")
    return proc, f"opc.tcp://127.0.0.1:{port}/cloudapc"


def short_case_study(folder: Path, hours: float = 6.0, backstop_ms: int | None = None,
                     horizon_h: float = 0.5) -> Path:
    """The case study cut to its first ``hours``, judged every ``horizon_h``; with
    ``backstop_ms``, the sandboxes' wall-clock backstop raised to it (it changes nothing unless
    it fires)."""
    text = (ROOT / "cloudapc/scenarios/case_study.toml").read_text(encoding="utf-8")
    text = text.replace("duration_h = 6.0", f"duration_h = {hours}")
    text = text.replace("horizon_h = 0.5", f"horizon_h = {horizon_h}")
    if backstop_ms is not None:
        text += f"\n[site]\nbackstop_ms = {backstop_ms}\n"
    path = folder / f"case_study_{hours:g}h_{horizon_h:g}.toml"
    path.write_text(text, encoding="utf-8")
    return path


def plant_map(path: Path, url: str) -> Path:
    """A mapping file at ``path`` for the surge tank ``plant serve`` serves at ``url``, as a
    real plant's would be written (docs/deployment.md)."""
    at = "ns=2;s=surge-tank."
    path.write_text(f'url = "{url}"\n[outputs]\nv = "{at}outputs.v"\n'
                    f'rho = "{at}outputs.rho"\n[inputs]\nq_i = "{at}inputs.q_i"\n'
                    f'q_w = "{at}inputs.q_w"\n[disturbances]\n'
                    f'rho_i = "{at}disturbances.rho_i"\n', encoding="utf-8")
    return path


def horizons_in(ledger: Path) -> int:
    """How many horizons the ledger holds (0 before it exists)."""
    from cloudapc.ledger import Ledger

    if not ledger.exists():
        return 0
    with Ledger(ledger, readonly=True) as book:
        return len(book.rows("SELECT idx FROM horizons"))


def keys(folder: Path, *sites: str) -> Path:
    """An operator authority in ``folder`` with the cloud's identity (127.0.0.1) and each
    site's."""
    make_authority(folder)
    issue(folder, CLOUD_NAME, ("127.0.0.1",))
    for s in sites:
        issue(folder, site_name(s))
    return folder


def cloud(ops: Path, ledger: Path, sites: list[str], *args: str, port: int | None = None,
          log: Path | None = None) -> tuple[subprocess.Popen[str], str]:
    """``serve`` for ``sites`` with the keys in ``ops``, recording into ``ledger``, once it
    listens; its URL. Its log (stderr) goes to ``log``."""
    port = port or free_port()
    argv = command("serve", "--keys", str(ops), "--port", str(port), "--ledger", str(ledger),
                   "--verbose", *[a for s in sites for a in ("--site", s)], *args)
    err = open(log, "a") if log is not None else subprocess.PIPE  # noqa: SIM115
    proc = subprocess.Popen(argv, cwd=ROOT, text=True, stdout=subprocess.PIPE, stderr=err)
    _started(proc, "serve")
    return proc, f"wss://127.0.0.1:{port}"


def site(ops: Path, name: str, plant_url: str, cloud_url: str, out: Path, *args: str
         ) -> subprocess.Popen[str]:
    """``site`` ``name`` on the plant at ``plant_url``, linked to the cloud at ``cloud_url``,
    writing its record to ``out``."""
    return subprocess.Popen(command("site", "--keys", str(ops), "--name", name, "--plant",
                                    plant_url, "--cloud", cloud_url, "--out", str(out), *args),
                            cwd=ROOT, text=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env={**os.environ, "COLUMNS": "200"})


def finished(proc: subprocess.Popen[str], out: Path, timeout_s: float) -> dict[str, Any]:
    """The site's record once it has run to its end (the test fails with its stderr if it
    does not)."""
    try:
        _, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        raise AssertionError(f"the site did not finish in {timeout_s} s: {err[-3000:]}"
                             ) from None
    assert proc.returncode == 0, err[-3000:]
    data: dict[str, Any] = json.loads(out.read_text(encoding="utf-8"))
    data["stderr"] = err
    return data


def stop(*procs: subprocess.Popen[str]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()


def wait_until(what: str, check: Any, timeout_s: float, every_s: float = 0.1) -> None:
    end = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > end:
            raise AssertionError(f"not within {timeout_s} s: {what}")
        time.sleep(every_s)


class Relay:
    """A TCP relay on 127.0.0.1 to a local ``port`` that can be cut, as a network or a server
    that went away: while cut, every connection through it is closed and a new one is accepted
    only to be closed at once (the plant behind it runs on, holding its last commands)."""

    def __init__(self, port: int) -> None:
        import threading

        self.target = port
        self.listener = socket.socket()
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(16)
        self.port = int(self.listener.getsockname()[1])
        self.cut = threading.Event()
        self.open: list[socket.socket] = []
        self.lock = threading.Lock()
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        import threading

        while True:
            try:
                near, _ = self.listener.accept()
            except OSError:
                return
            if self.cut.is_set():
                near.close()
                continue
            try:
                far = socket.create_connection(("127.0.0.1", self.target), timeout=5)
            except OSError:
                near.close()
                continue
            far.settimeout(None)
            with self.lock:
                self.open += [near, far]
            for a, b in ((near, far), (far, near)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(a: socket.socket, b: socket.socket) -> None:
        try:
            while data := a.recv(65536):
                b.sendall(data)
        except OSError:
            pass
        for s in (a, b):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def down(self) -> None:
        self.cut.set()
        with self.lock:
            gone, self.open = self.open, []
        for s in gone:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()

    def up(self) -> None:
        self.cut.clear()

    def close(self) -> None:
        self.down()
        self.listener.close()
