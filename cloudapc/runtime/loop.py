"""The competition loop in one process (DESIGN.md, the seed's Fig. 1): the site's half
(``cloudapc/site/loop.py``: the plant, its checks, the safety layer, the local PI) and the
cloud's (``cloud.py``: every controller in shadow, the selector, the ledger) joined by a link in
process (``cloudapc/link/local.py``), on a simulated clock: each sample takes as long as it
takes. ``cloudapc-market compete`` runs this; ``cloudapc-site`` and ``cloudapc-market serve``
run the same halves in two processes (docs/deployment.md).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from cloudapc.ledger import RatingBook, RunRecorder
from cloudapc.link.local import InProcessLink
from cloudapc.market import Session
from cloudapc.protocol import PlantSpec
from cloudapc.runtime.cloud import CloudLoop
from cloudapc.runtime.records import RunResult
from cloudapc.scenarios import Scenario
from cloudapc.site import LOCAL_PI_NAME, PlantGateway, simulated
from cloudapc.site.loop import SiteLoop

Progress = Callable[[int], None]


def run(
    scenario: Scenario,
    sessions: Sequence[Session],
    initial: str = LOCAL_PI_NAME,
    compete: bool = True,
    progress: Progress | None = None,
    recorder: RunRecorder | None = None,
    ratings: RatingBook | None = None,
    spec: PlantSpec | None = None,
    plant: PlantGateway | None = None,
) -> RunResult:
    """Run ``scenario`` with started ``sessions``.

    ``compete``: run every session in shadow and hand the plant over at each horizon's end; if
    False only ``initial`` controls (the local PI standing by as fallback), the seed's
    "controller alone". A session with a verdict is excluded for the rest of the horizon and
    restarted before the next one, at most ``site.max_restarts`` times a run.
    ``recorder``: the ledger, written at each horizon's end. ``ratings``: the vendors' ratings
    so far (neutral without), held against the site's ``min_rating`` and updated as each
    horizon ends. ``spec``: what the sessions were started with, and a restarted one is again
    (default the scenario's nominal spec). ``plant``: the plant to run on (default the
    scenario's, simulated here with its faults; ``site/gateway.py``).
    """
    sc = scenario
    cloud = CloudLoop(sc, sessions, initial, compete, recorder, ratings, spec)
    if plant is None:
        plant = simulated(sc.model, sc.true_plant, sc.disturbance_samples(),
                          sc.disturbance_measured, sc.faults)
    site = SiteLoop(sc, plant, InProcessLink(cloud, sc.model, sc.faults), initial,
                    cloud.pool.spec)
    for k in range(sc.n_samples):
        site.sample(k)
        if progress is not None:
            progress(k + 1)
    site.finish()
    return cloud.result()
