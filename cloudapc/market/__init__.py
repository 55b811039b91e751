"""The market: discovery of installed plugins and the sessions that host them."""

from cloudapc.market.discovery import PluginEntry, UnknownPlugin, installed_plugins
from cloudapc.market.isolation import IsolationUnavailable, SandboxSettings
from cloudapc.market.registry import RefusedPlugin, Registry, find_plugin, registry
from cloudapc.market.sandboxed import SandboxSession
from cloudapc.market.session import (
    Budget,
    InProcessSession,
    Session,
    SessionError,
    TickResult,
    Verdict,
    check_move,
    load_controller,
)

__all__ = [
    "Budget", "InProcessSession", "IsolationUnavailable", "PluginEntry", "RefusedPlugin",
    "Registry", "SandboxSession",
    "SandboxSettings", "Session", "SessionError", "TickResult", "UnknownPlugin", "Verdict",
    "check_move", "find_plugin", "installed_plugins", "load_controller", "registry",
]
