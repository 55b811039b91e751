"""A vendor session whose controller runs in its own sandbox host process, behind the wire.

The platform starts ``python -m sandbox.host`` (inside bwrap where it works, see
:mod:`sandbox.isolation`), speaks the wire protocol over two dedicated pipes, and reads the
host's stdout and stderr (the vendor's prints) into the run's log, truncated. It waits for an
answer only until the tick's deadline; after any verdict the whole sandbox is killed.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import asdict, dataclass, field
from importlib.metadata import EntryPoint
from pathlib import Path
from typing import NoReturn

from cloudapc.market.discovery import PluginEntry
from cloudapc.market.session import (
    Session,
    SessionError,
    TickResult,
    Verdict,
    check_move,
    check_version,
)
from cloudapc.market.signing import SigningError
from cloudapc.market.trust import Admission
from cloudapc.protocol import ConstraintsUpdate, PlantSpec
from cloudapc.wire import (
    MAX_FRAME,
    WIRE_VERSION,
    Answer,
    Bye,
    Constraints,
    Failure,
    Hello,
    Init,
    Ready,
    Tick,
    Welcome,
    WireError,
    decode_reply,
    encode,
    parse_length,
)
from sandbox.isolation import Limits, PidsCgroup, bwrap, launch_command, sandbox_env

LOG_CAP = 64 << 10  # bytes of a vendor's prints kept per sandbox start
_warned = False


def echo_plugin() -> PluginEntry:
    """The sandbox host's built-in echo controller, to time the channel alone."""
    return PluginEntry(name=":echo:", value="sandbox.host:Echo", distribution="cloudapc",
                       version="-", entry_point=EntryPoint(":echo:", "sandbox.host:Echo",
                                                           "cloudapc.benchmark"))


class IsolationUnavailable(SessionError):
    """``require_isolation`` is set and bwrap cannot run here."""


def warn_once_without_isolation() -> None:
    global _warned
    if not _warned:
        _warned = True
        print("cloudapc: WARNING: bubblewrap (bwrap) is not usable here, so vendor plugins run "
              "with resource limits only, NOT isolated (they can reach the network and the "
              "files of this user). Install bubblewrap, or set require_isolation = true under "
              "[site] to refuse to run.", file=sys.stderr)


@dataclass(frozen=True)
class SandboxSettings:
    """``admission``: the signature check made before every start (None: no check, for tests
    that build sessions by hand)."""

    limits: Limits = field(default_factory=Limits)
    require_isolation: bool = False
    log_dir: Path | None = None
    start_timeout_s: float = 60.0
    admission: Admission | None = None


def _drain(fd: int, path: Path | None) -> None:
    """Copy a host's stdout/stderr into its log, up to LOG_CAP bytes; discard the rest."""
    kept = 0
    out = path.open("ab") if path is not None else None
    try:
        while True:
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            if out is not None and kept < LOG_CAP:
                piece = chunk[: LOG_CAP - kept]
                out.write(piece)
                kept += len(piece)
                if kept >= LOG_CAP:
                    out.write(b"\n[cloudapc: log truncated]\n")
                out.flush()
    finally:
        os.close(fd)
        if out is not None:
            out.close()


class SandboxSession(Session):
    """One plugin in one sandbox host; :meth:`stop` kills it, :meth:`start` brings a new one."""

    hosting = "sandboxed"

    def __init__(self, plugin: PluginEntry, n_u: int, settings: SandboxSettings) -> None:
        self.name = plugin.name
        self.plugin = plugin
        self.n_u = n_u
        self.settings = settings
        self.isolated = bwrap() is not None
        if not self.isolated:
            if settings.require_isolation:
                raise IsolationUnavailable(
                    f"require_isolation is set but bubblewrap (bwrap) cannot run here, so "
                    f"plugin {plugin.name!r} is refused; install bubblewrap")
            warn_once_without_isolation()
        self.proc: subprocess.Popen[bytes] | None = None
        self._cgroup: PidsCgroup | None = None
        self._buf = bytearray()
        self._pending: tuple[Verdict, str] | None = None
        self._k = -1
        self._wants = (False, False)
        #: how long a tick's write or a constraints update may take (set to the site's tick
        #: deadline by the runtime)
        self.tick_write_s = 1.0
        self.starts = 0
        self.log_path: Path | None = None
        self.log_paths: list[str] = []

    # -- life cycle -----------------------------------------------------------------------
    def launch(self, spec: PlantSpec) -> None:
        """Start the host and send it the plant spec; :meth:`wait_ready` finishes the start.
        The plugin's signature is checked again first, at every start."""
        if self.settings.admission is not None:
            try:
                self.settings.admission.require(self.plugin)
            except SigningError as exc:
                raise SessionError(str(exc)) from None
        self.starts += 1
        self._buf.clear()
        self._pending = None
        to_host_r, self._wfd = os.pipe()
        self._rfd, from_host_w = os.pipe()
        log_r, log_w = os.pipe()
        os.set_blocking(self._wfd, False)
        limits = json.dumps(asdict(self.settings.limits))
        inner = [sys.executable, "-m", "sandbox.host", "--plugin", self.name,
                 "--rfd", str(to_host_r), "--wfd", str(from_host_w), "--limits", limits]
        self._cgroup = PidsCgroup(self.settings.limits.processes)
        cmd = launch_command(self.name, inner, self.settings.limits, self.isolated,
                             self._cgroup)
        if self.settings.log_dir is not None:  # one file per sandbox start
            self.log_path = self.settings.log_dir / f"{self.name}-{uuid.uuid4().hex[:8]}.log"
            self.log_paths.append(str(self.log_path))
        try:
            self.proc = subprocess.Popen(
                cmd, pass_fds=(to_host_r, from_host_w), stdin=subprocess.DEVNULL,
                stdout=log_w, stderr=log_w, start_new_session=True, cwd="/",
                env=sandbox_env(self.name))
        except OSError as exc:
            for fd in (self._wfd, self._rfd, log_r):
                os.close(fd)
            raise SessionError(f"plugin {self.name!r}: cannot start its sandbox: {exc}") from None
        finally:
            for fd in (to_host_r, from_host_w, log_w):
                os.close(fd)
        threading.Thread(target=_drain, args=(log_r, self.log_path), daemon=True).start()
        self._spec = spec
        try:
            self._send(Hello())
        except (TimeoutError, WireError) as exc:
            self.stop()
            raise SessionError(f"plugin {self.name!r}: its sandbox failed at start ({exc})"
                               ) from None

    def wait_ready(self) -> None:
        deadline = time.monotonic() + self.settings.start_timeout_s
        welcome = self._expect(deadline, "start")
        if not isinstance(welcome, Welcome):
            self._fail_start(welcome)
        if welcome.wire_version != WIRE_VERSION:
            self.stop()
            raise SessionError(f"plugin {self.name!r}: its host speaks wire version "
                               f"{welcome.wire_version}, the platform {WIRE_VERSION}")
        try:
            check_version(self.name, welcome.info.protocol_version)
        except SessionError:
            self.stop()
            raise
        self.info = welcome.info
        try:
            self._send(Init(spec=self._spec), deadline)
        except (TimeoutError, WireError) as exc:
            self.stop()
            raise SessionError(f"plugin {self.name!r}: its sandbox failed at init ({exc})"
                               ) from None
        ready = self._expect(deadline, "init")
        if not isinstance(ready, Ready):
            self._fail_start(ready)

    def start(self, spec: PlantSpec) -> None:
        self.launch(spec)
        self.wait_ready()

    def _fail_start(self, reply: object) -> NoReturn:
        self.stop()
        why = reply.message if isinstance(reply, Failure) else f"unexpected {reply!r:.100}"
        raise SessionError(f"plugin {self.name!r}: {why}")

    def _expect(self, deadline: float, what: str) -> Welcome | Ready | Answer | Failure:
        try:
            return self._read(deadline)
        except TimeoutError:
            self.stop()
            raise SessionError(f"plugin {self.name!r}: no answer to {what} within "
                               f"{self.settings.start_timeout_s:g} s") from None
        except (WireError, EOFError) as exc:
            code = self._exit_code()
            self.stop()
            raise SessionError(f"plugin {self.name!r}: its sandbox failed at {what} ({exc}"
                               f"{f', exit status {code}' if code is not None else ''}); "
                               f"see {self.log_path or 'its log'}") from None

    def stop(self) -> None:
        """Kill the whole sandbox: bwrap's PID namespace takes every process inside with it."""
        if self.proc is not None:
            if self.proc.returncode is None:  # never signal a pid that was already reaped
                try:
                    os.killpg(self.proc.pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
            self.proc = None
            for fd in (self._wfd, self._rfd):
                try:
                    os.close(fd)
                except OSError:
                    pass
            self._wfd = self._rfd = -1  # never reuse a number the system may hand out again
        if self._cgroup is not None:
            self._cgroup.remove()
            self._cgroup = None

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            try:
                self._send(Bye(), time.monotonic() + 0.1)
                self.proc.wait(timeout=2)
            except (subprocess.TimeoutExpired, TimeoutError, WireError):
                pass
        self.stop()

    def _exit_code(self) -> int | None:
        """The host's exit status if it has exited; never waits."""
        return None if self.proc is None else self.proc.poll()

    # -- the channel ----------------------------------------------------------------------
    def _send(self, message: Hello | Init | Tick | Constraints | Bye,
              deadline: float | None = None) -> None:
        """Write one frame without ever blocking past ``deadline`` (a host that stops reading
        fills the pipe): TimeoutError then; WireError when the pipe is broken."""
        data = memoryview(encode(message))
        limit = deadline if deadline is not None else (
            time.monotonic() + self.settings.start_timeout_s)
        while data:
            try:
                n = os.write(self._wfd, data)
            except BlockingIOError:
                remaining = limit - time.monotonic()
                if remaining <= 0 or not self._poll(self._wfd, select.POLLOUT, remaining):
                    raise TimeoutError from None
                continue
            except OSError as exc:
                raise WireError(f"the host's channel is broken ({exc.__class__.__name__})"
                                ) from None
            data = data[n:]

    @staticmethod
    def _poll(fd: int, event: int, timeout_s: float) -> bool:
        poller = select.poll()  # poll, not select: no limit on the descriptor's number
        poller.register(fd, event | select.POLLHUP | select.POLLERR)
        return bool(poller.poll(max(0.0, timeout_s) * 1000.0))

    def _read(self, deadline: float) -> Welcome | Ready | Answer | Failure:
        """One reply frame, or TimeoutError / EOFError / WireError."""
        need = 4
        while True:
            if len(self._buf) >= 4:
                need = 4 + parse_length(bytes(self._buf[:4]))
                if len(self._buf) >= need:
                    body = bytes(self._buf[4:need])
                    del self._buf[:need]
                    return decode_reply(body)
            # past the deadline, still take what is already there (a zero-timeout poll):
            # an answer that came in time must not be lost to another vendor's slowness
            if not self._poll(self._rfd, select.POLLIN, deadline - time.monotonic()):
                raise TimeoutError
            chunk = os.read(self._rfd, max(65536, need - len(self._buf)))
            if not chunk:
                raise EOFError("the host closed its channel")
            self._buf += chunk
            if len(self._buf) > MAX_FRAME + 4:
                raise WireError(f"more than {MAX_FRAME} bytes in one answer")

    # -- per sample -----------------------------------------------------------------------
    def submit(self, tick: Tick) -> None:
        self._k = tick.k
        self._wants = (tick.shadow is not None, tick.mode != "observe")
        if self.proc is None:
            self._pending = ("crash", "the sandbox is not running")
            return
        try:
            self._send(tick, time.monotonic() + self.tick_write_s)
        except TimeoutError:
            self._pending = ("timeout", "the host stopped reading its ticks")
        except WireError as exc:
            self._pending = ("crash", f"the sandbox is gone ({exc})")

    def collect(self, deadline: float) -> TickResult:
        if self._pending is not None:
            return self._verdict(*self._pending)
        try:
            reply = self._read(deadline)
        except TimeoutError:
            return self._verdict("timeout", "no answer by the deadline")
        except EOFError:
            code = self._exit_code()
            return self._verdict("crash", f"the sandbox exited (status {code})")
        except WireError as exc:
            return self._verdict("protocol", str(exc))
        if not isinstance(reply, Answer) or reply.k != self._k:
            return self._verdict("protocol", f"expected the answer to tick {self._k}, got "
                                             f"{reply!r:.120}")
        if reply.error is not None:
            kind: Verdict = "protocol" if "protocol:" in reply.error else "crash"
            return self._verdict(kind, reply.error)
        want_shadow, want_u = self._wants
        if (reply.shadow_u is None) == want_shadow or (reply.u is None) == want_u:
            return self._verdict("protocol", "the answer lacks a move the tick asked for, or "
                                             "holds one it did not")
        shadow = u = None
        if reply.shadow_u is not None:
            shadow, v, detail = check_move(list(reply.shadow_u), self.n_u, "shadow_step")
            if v is not None:
                return self._verdict(v, detail)
        if reply.u is not None:
            u, v, detail = check_move(list(reply.u), self.n_u, "step")
            if v is not None:
                return self._verdict(v, detail)
        return TickResult(shadow, u)

    def _verdict(self, verdict: Verdict, detail: str) -> TickResult:
        """A verdict; the runtime stops the sandbox after it has collected every answer, so
        that killing this one never delays the others."""
        return TickResult(None, None, verdict, detail[:500])

    def constraints(self, update: ConstraintsUpdate) -> str | None:
        if self.proc is None:
            return "constraints: the sandbox is not running"
        deadline = time.monotonic() + self.tick_write_s
        try:
            self._send(Constraints(update=update), deadline)
            reply = self._read(deadline)
        except (TimeoutError, EOFError, WireError, OSError) as exc:
            self.stop()
            return f"constraints: {exc.__class__.__name__}: {exc}"
        return None if isinstance(reply, Ready) else f"constraints: {reply!r:.120}"
