"""Vendor sessions: one controller, its verbs called with checks, its failures turned to faults.

In this version a plugin runs in the platform's process, loaded through pluggy from its entry
point. Every call is guarded: an exception or a malformed answer becomes a fault string and
never reaches the loop.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import pluggy

from cloudapc.market.discovery import PluginEntry
from cloudapc.protocol import (
    PROTOCOL_VERSION,
    ConstraintsUpdate,
    Controller,
    ControllerHooks,
    ControllerInfo,
    Observation,
    PlantSpec,
)


class SessionError(RuntimeError):
    """A plugin that cannot be started; the message names the plugin and what went wrong."""


def load_controller(plugin: PluginEntry) -> Controller:
    """Import a plugin's module through pluggy and ask it for a controller."""
    pm = pluggy.PluginManager("cloudapc")
    pm.add_hookspecs(ControllerHooks)
    try:
        module = plugin.entry_point.load()
        pm.register(module, name=plugin.name)
        pm.check_pending()
        controllers = pm.hook.cloudapc_controller()
    except Exception as exc:  # a broken plugin must not take the platform down
        raise SessionError(f"plugin {plugin.name!r} ({plugin.distribution} {plugin.version}) "
                           f"failed to load: {type(exc).__name__}: {exc}") from None
    if len(controllers) != 1 or not isinstance(controllers[0], Controller):
        raise SessionError(f"plugin {plugin.name!r}: the hook cloudapc_controller must return "
                           f"one cloudapc.protocol.Controller, got {controllers!r}")
    return controllers[0]


class Session:
    """A controller and the checks around each of its verbs.

    The verbs return ``(move, fault)``: a move of the right length with finite values and no
    fault, or None and a one-line reason.
    """

    def __init__(self, name: str, controller: Controller, n_u: int) -> None:
        self.name = name
        self.controller = controller
        self.n_u = n_u
        info = getattr(type(controller), "info", None)
        if not isinstance(info, ControllerInfo):
            raise SessionError(f"controller {name!r} has no ControllerInfo in its `info`")
        if info.protocol_version.split(".")[0] != PROTOCOL_VERSION.split(".")[0]:
            raise SessionError(f"controller {name!r} speaks protocol {info.protocol_version}, "
                               f"the platform {PROTOCOL_VERSION}")
        self.info = info

    def init(self, spec: PlantSpec) -> None:
        try:
            self.controller.init(spec)
        except Exception as exc:
            raise SessionError(f"controller {self.name!r} refused the plant spec: "
                               f"{type(exc).__name__}: {exc}") from None

    def _move(self, verb: str, obs: Observation) -> tuple[list[float] | None, str | None]:
        try:
            raw = getattr(self.controller, verb)(obs)
        except Exception as exc:
            return None, f"{verb} raised {type(exc).__name__}: {exc}"
        return self._check(verb, raw)

    def _check(self, verb: str, raw: object) -> tuple[list[float] | None, str | None]:
        if isinstance(raw, str | bytes | bytearray) or (
                not isinstance(raw, Sequence) and not hasattr(raw, "tolist")):
            return None, f"{verb} returned {type(raw).__name__}, not a sequence of floats"
        try:
            u = [float(v) for v in (raw.tolist() if hasattr(raw, "tolist") else raw)]  # type: ignore[union-attr]
        except Exception:  # whatever a hostile answer raises on conversion is its fault
            return None, f"{verb} returned something other than numbers"
        if len(u) != self.n_u:
            return None, f"{verb} returned {len(u)} values, the plant has {self.n_u} inputs"
        if not all(math.isfinite(v) for v in u):
            return None, f"{verb} returned a non-finite move"
        return u, None

    def shadow_step(self, obs: Observation) -> tuple[list[float] | None, str | None]:
        return self._move("shadow_step", obs)

    def step(self, obs: Observation) -> tuple[list[float] | None, str | None]:
        return self._move("step", obs)

    def _notify(self, verb: str, arg: object) -> str | None:
        try:
            getattr(self.controller, verb)(arg)
        except Exception as exc:
            return f"{verb} raised {type(exc).__name__}: {exc}"
        return None

    def observe(self, obs: Observation) -> str | None:
        return self._notify("observe", obs)

    def handover(self, obs: Observation) -> str | None:
        return self._notify("handover", obs)

    def constraints(self, update: ConstraintsUpdate) -> str | None:
        return self._notify("constraints", update)
