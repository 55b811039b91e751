"""What runs at the plant: the local fallback PI, the safety layer, fault detection and the plant
gateway (with the faults a scenario injects into the simulated plant)."""

from cloudapc.site.faults import FaultInjector
from cloudapc.site.gateway import (
    FaultyGateway,
    PlantGateway,
    Sensed,
    SimulatedGateway,
    Truth,
    simulated,
)
from cloudapc.site.local_pi import LOCAL_PI_NAME, SITE_TUNING, LocalPI
from cloudapc.site.monitor import Finding, Reading, SiteMonitor
from cloudapc.site.safety import SafetyLayer

__all__ = ["LOCAL_PI_NAME", "FaultInjector", "FaultyGateway", "Finding", "LocalPI",
           "PlantGateway", "Reading", "SITE_TUNING", "SafetyLayer", "Sensed", "SimulatedGateway",
           "SiteMonitor", "Truth", "simulated"]
