"""Conformance fixture checked by its path (``cloudapc-conformance PATH``): a well-behaved PI on
cloudapc.sdk that needs nothing but cloudapc, since a plugin installed from its path brings no
other distribution into its sandbox."""

import numpy as np

from cloudapc.protocol import Controller, ControllerInfo, hookimpl
from cloudapc.sdk import FeedbackController, pi_matrix

TUNING = {"surge-tank": ([84.0, -1505.7], [50.0, 75.0])}


class Standalone(FeedbackController):
    info = ControllerInfo(name="kitfix-standalone", version="0.0.1",
                          vendor="Conformance Fixtures Ltd", price=1.0, bandwidth=40.0)

    def design(self, spec):
        K, a = TUNING[spec.plant]
        return pi_matrix(np.diag(K), np.diag(a))


@hookimpl
def cloudapc_controller() -> Controller:
    return Standalone()
