"""The tame twin of ``hostile_starve``: the same controller behind the same gate, no attack."""

from cloudapc.protocol import ControllerInfo, hookimpl
from hostile_starve import Starve


class Tame(Starve):
    info = ControllerInfo(name="hostile_starve_tame", version="0.0.1",
                          vendor="Hostile Fixtures Ltd")
    attack = False


@hookimpl
def cloudapc_controller():
    return Tame()
