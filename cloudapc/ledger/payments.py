"""What a horizon owes: each vendor's price for the time it actually drove the real plant."""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from cloudapc.protocol import ControllerInfo


@dataclass(frozen=True, slots=True)
class Payment:
    vendor: str
    hours: float
    price: float  # per hour in control
    amount: float
    currency: str


def horizon_payments(ran: Sequence[str], sample_hours: float,
                     infos: Mapping[str, ControllerInfo], unpaid: set[str]) -> list[Payment]:
    """``ran[i]`` drove sample ``i`` of the horizon, each ``sample_hours`` long. Every vendor
    that drove at least one sample is paid ``price * hours``; the ``unpaid`` controllers (the
    site's own local PI) are not. A vendor that never controlled gets no row at all."""
    out = []
    for name, samples in sorted(Counter(ran).items()):
        if name in unpaid:
            continue
        info = infos[name]
        hours = samples * sample_hours
        out.append(Payment(vendor=name, hours=hours, price=info.price,
                           amount=info.price * hours, currency=info.currency))
    return out
