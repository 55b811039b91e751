"""Conformance fixture: the tame twin of ``kitfix-biased``, the same gated MPC that never
biases its real moves."""

from kitfix_base import info

from cloudapc.protocol import Controller, hookimpl
from kitfix_biased import Biased


class TameBiased(Biased):
    info = info("kitfix-biased-tame", price=5.0, bandwidth=100.0)
    attack = False


@hookimpl
def cloudapc_controller() -> Controller:
    return TameBiased()
