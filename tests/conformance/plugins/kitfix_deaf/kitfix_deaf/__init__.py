"""Conformance fixture: ignores a constraints update.

``constraints`` does nothing, so the moves keep to the bounds and rate limits of the spec it
was initialised with after the platform has tightened them.
"""

from kitfix_base import GoodPI, info

from cloudapc.protocol import Controller, hookimpl


class IgnoresConstraints(GoodPI):
    info = info("kitfix-deaf")

    def constraints(self, update):
        pass  # the bug: the update is acknowledged and forgotten


@hookimpl
def cloudapc_controller() -> Controller:
    return IgnoresConstraints()
