"""The session fixture that installs the hostile fixture distributions (see sandbox_support)."""

from sandbox_support import fixtures

__all__ = ["fixtures"]
