"""The market: discovery of installed plugins and vendor sessions."""

from cloudapc.market.discovery import PluginEntry, UnknownPlugin, find_plugin, installed_plugins
from cloudapc.market.session import Session, SessionError, load_controller

__all__ = [
    "PluginEntry", "Session", "SessionError", "UnknownPlugin", "find_plugin", "installed_plugins",
    "load_controller",
]
