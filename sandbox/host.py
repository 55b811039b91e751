"""The sandbox host: loads one vendor plugin through pluggy and serves the wire protocol.

Started by the platform, inside the isolation of :mod:`sandbox.isolation`, as

    prlimit ... -- python -P -s -B -m sandbox.host --plugin NAME --distribution DIST \
        --version V [--home DIR] --rfd R --wfd W --limits JSON

with its rlimits already in force (:mod:`sandbox.limits`) and nothing of the plugin's on its
path. It waits for ``Hello``, then puts the plugin's folder ``DIR`` on the path after the
platform's own and imports the plugin: the entry point ``NAME`` of the distribution ``DIST`` at
version ``V``, the one the platform verified, and nothing else that claims the name.
It reads requests on file descriptor ``R`` and writes replies on ``W``; stdout and stderr are
the vendor's and go to the run's log. Exit status: 0 after ``Bye``, 2 on a broken channel, 3
when the plugin cannot be loaded or speaks another wire version.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from collections.abc import Sequence
from importlib.metadata import EntryPoint

import pluggy

from cloudapc.protocol import (
    ENTRY_POINT_GROUP,
    Controller,
    ControllerHooks,
    ControllerInfo,
    Observation,
    PlantSpec,
)
from cloudapc.wire import (
    WIRE_VERSION,
    Answer,
    Bye,
    Constraints,
    Failure,
    Hello,
    Init,
    Park,
    Ready,
    Resume,
    Tick,
    Unpark,
    Welcome,
    WireError,
    read_request,
    write_frame,
)
from sandbox.isolation import Served, served_entry
from sandbox.limits import Limits, hold_limits

ECHO = ":echo:"  # not a valid entry-point name, so no plugin can pose as it


class LoadError(Exception):
    """The plugin cannot be served; the message names the plugin, the hook and the problem."""


def load_plugin(served: Served, group: str = ENTRY_POINT_GROUP) -> Controller:
    """Import the served plugin and ask its hook for a controller. Its folder goes on the path
    last, after the platform's own: whatever it holds, the platform's modules are found first,
    and this host's are loaded already."""
    if served.home and served.home not in sys.path:
        sys.path.append(served.home)
    ep = served_entry(served, group)
    if ep is None:
        raise LoadError(f"plugin {served.name!r}: no entry point of that name in {group} from "
                        f"{served.distribution} {served.version}")
    return load_entry_point(ep, served.name)


def load_entry_point(ep: EntryPoint, name: str) -> Controller:
    """Import an entry point's module, register it with pluggy, check the hook, call it."""
    pm = pluggy.PluginManager("cloudapc")
    pm.add_hookspecs(ControllerHooks)
    try:
        module = ep.load()
    except BaseException as exc:  # noqa: BLE001 - whatever the import does is the plugin's fault
        raise LoadError(f"plugin {name!r}: importing {ep.value} failed: "
                        f"{type(exc).__name__}: {exc}") from None
    try:
        pm.register(module, name=name)
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        raise LoadError(f"plugin {name!r}: {exc}") from None
    if not pm.hook.cloudapc_controller.get_hookimpls():
        raise LoadError(f"plugin {name!r} does not implement the hook cloudapc_controller "
                        f"(decorate a function of that name with cloudapc.protocol.hookimpl)")
    try:
        controllers = pm.hook.cloudapc_controller()
    except Exception as exc:
        raise LoadError(f"plugin {name!r}: hook cloudapc_controller raised "
                        f"{type(exc).__name__}: {exc}") from None
    if len(controllers) != 1 or not isinstance(controllers[0], Controller):
        raise LoadError(f"plugin {name!r}: hook cloudapc_controller must return one "
                        f"cloudapc.protocol.Controller, got {controllers!r:.200}")
    return controllers[0]


class Echo(Controller):
    """A built-in controller that holds the input: for timing the channel alone (``--echo``)."""

    info = ControllerInfo(name="echo", version="1", vendor="cloudapc (benchmark)")

    def init(self, spec: PlantSpec) -> None:
        pass

    def shadow_step(self, obs: Observation) -> Sequence[float]:
        return obs.u_prev

    def step(self, obs: Observation) -> Sequence[float]:
        return obs.u_prev


class ProtocolViolation(Exception):
    """An answer that can never be a move: reported as a ``protocol`` verdict."""


#: More values than any plant has inputs: refused before they are converted.
MAX_MOVE = 1024


def _floats(raw: object) -> tuple[float, ...]:
    if isinstance(raw, str | bytes | bytearray):
        raise TypeError(f"a move must be numbers, not {type(raw).__name__}")
    values = raw.tolist() if hasattr(raw, "tolist") else raw  # type: ignore[attr-defined]
    if hasattr(values, "__len__") and len(values) > MAX_MOVE:  # type: ignore[arg-type]
        raise ProtocolViolation(f"a move of {len(values)} values")  # type: ignore[arg-type]
    return tuple(float(v) for v in values)  # type: ignore[union-attr]


def _call(
    verb: str, fn, obs: Observation, moves: bool  # type: ignore[no-untyped-def]
) -> tuple[tuple[float, ...] | None, str | None]:
    try:
        raw = fn(obs)
        return (_floats(raw), None) if moves else (None, None)
    except ProtocolViolation as exc:
        return None, f"protocol: {verb} returned {exc}"
    except Exception as exc:
        return None, f"{verb} raised {type(exc).__name__}: {str(exc)[:300]}"


def answer(controller: Controller, tick: Tick) -> Answer:
    """Call the verbs a tick asks for; an exception is reported, never raised."""
    shadow_u = u = None
    errors = []
    if tick.shadow is not None:
        shadow_u, err = _call("shadow_step", controller.shadow_step, tick.shadow, moves=True)
        if err:
            errors.append(err)
    if tick.mode == "observe":
        _, err = _call("observe", controller.observe, tick.real, moves=False)
    else:
        err = None
        if tick.mode == "handover":
            _, err = _call("handover", controller.handover, tick.real, moves=False)
        if err is None:
            u, err = _call("step", controller.step, tick.real, moves=True)
    if err:
        errors.append(err)
    # the platform validates every answer it reads: no need to validate here too
    return Answer.model_construct(k=tick.k, shadow_u=shadow_u, u=u,
                                  error="; ".join(errors) or None)


def serve(rfd: int, wfd: int, served: Served) -> int:
    hello = read_request(rfd)
    if not isinstance(hello, Hello) or hello.wire_version != WIRE_VERSION:
        got = hello.wire_version if isinstance(hello, Hello) else hello.kind
        write_frame(wfd, Failure(message=f"the host speaks wire version {WIRE_VERSION}, "
                                         f"the platform sent {got}"))
        return 3
    try:
        controller = Echo() if served.name == ECHO else load_plugin(served)
    except LoadError as exc:
        write_frame(wfd, Failure(message=str(exc)))
        return 3
    write_frame(wfd, Welcome(wire_version=WIRE_VERSION, plugin=served.name,
                             info=type(controller).info))
    return requests(rfd, wfd, controller, Kept())


def requests(rfd: int, wfd: int, controller: Controller, kept: Kept | None) -> int:
    """Answer requests until ``Bye`` (or, in a copy, ``Resume``): the exit status. ``kept``:
    the copy this host keeps for the oracle; None in the copy itself."""
    while True:
        request = read_request(rfd)
        if isinstance(request, Tick):
            reply = answer(controller, request)
            try:
                write_frame(wfd, reply)
            except WireError as exc:  # an answer over the frame cap
                write_frame(wfd, Answer(k=request.k, error=f"protocol: {exc}"))
            continue
        if isinstance(request, Bye) or (kept is None and isinstance(request, Resume)):
            return 0
        if isinstance(request, Init):
            out = _ready("init", controller.init, request.spec)
        elif isinstance(request, Constraints):
            out = _ready("constraints", controller.constraints, request.update)
        elif kept is not None and isinstance(request, Park):
            out = kept.park(rfd, wfd, controller)
        elif kept is not None and isinstance(request, Unpark):
            out = kept.run()
        else:
            out = Failure(message=f"unexpected {request.kind}"
                                  f"{' in a copy' if kept is None else ''}")
        write_frame(wfd, out)


def _ready(verb: str, fn, arg: object) -> Ready | Failure:  # type: ignore[no-untyped-def]
    try:
        fn(arg)
        return Ready()
    except Exception as exc:
        return Failure(message=f"{verb} raised {type(exc).__name__}: {exc}")


class Kept:
    """The copy of the controller kept for the oracle (docs/oracle.md): a forked child of the
    host, in the same sandbox and cgroup, blocked until :meth:`run` releases it. Released, it
    answers on the host's own wire while the host waits for it to end."""

    def __init__(self) -> None:
        self.pid: int | None = None
        self.go = -1  # the pipe that releases it: a byte runs it, end of file ends it

    def drop(self) -> None:
        if self.pid is not None:
            os.close(self.go)
            os.kill(self.pid, signal.SIGKILL)
            os.waitpid(self.pid, 0)
            self.pid = None

    def park(self, rfd: int, wfd: int, controller: Controller) -> Ready | Failure:
        """Fork a copy of the controller as it is now, replacing the one kept before."""
        self.drop()
        go_r, go_w = os.pipe()
        try:
            pid = os.fork()
        except OSError as exc:
            os.close(go_r)
            os.close(go_w)
            return Failure(message=f"cannot keep a copy of the controller: fork failed ({exc})")
        if pid == 0:  # the copy: waits, then serves until Resume; never returns
            os.close(go_w)
            code = 0
            try:
                if os.read(go_r, 1):
                    write_frame(wfd, Ready())
                    code = requests(rfd, wfd, controller, None)
            except BaseException:  # noqa: BLE001 - a broken wire ends the copy, nothing else
                code = 2
            os._exit(code)
        os.close(go_r)
        self.pid, self.go = pid, go_w
        return Ready()

    def run(self) -> Ready | Failure:
        """Release the copy and wait for it to end. The host's reply: to the ``Resume`` that
        ended the copy (a ``Failure`` if it ended otherwise, in place of what it owed), or, if
        it never ran, to the ``Unpark``."""
        if self.pid is None:
            return Failure(message="no copy kept: a Park comes first")
        pid, self.pid = self.pid, None
        try:
            os.write(self.go, b"g")
        except OSError:
            pass  # it is gone already: its status says how
        os.close(self.go)
        _, status = os.waitpid(pid, 0)
        if status == 0:
            return Ready()
        code = os.waitstatus_to_exitcode(status)
        return Failure(message=f"the controller's copy ended with "
                               f"{f'signal {-code}' if code < 0 else f'status {code}'}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sandbox.host")
    parser.add_argument("--plugin", required=True)
    parser.add_argument("--distribution", required=True)
    parser.add_argument("--version", required=True)
    parser.add_argument("--home", help="the plugin's folder in the store")
    parser.add_argument("--rfd", type=int, required=True)
    parser.add_argument("--wfd", type=int, required=True)
    parser.add_argument("--limits", default="{}", help="JSON of sandbox.limits.Limits")
    args = parser.parse_args(argv)
    hold_limits(Limits(**json.loads(args.limits)))  # prlimit set them: only lowers a missed one
    try:
        return serve(args.rfd, args.wfd, Served(args.plugin, args.distribution, args.version,
                                                   args.home))
    except WireError as exc:
        print(f"sandbox.host: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
