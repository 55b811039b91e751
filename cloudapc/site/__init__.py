"""What runs at the plant: the local fallback PI, the safety layer and the plant gateway."""

from cloudapc.site.gateway import SimulatedPlant
from cloudapc.site.local_pi import LOCAL_PI_NAME, SITE_TUNING, LocalPI
from cloudapc.site.safety import SafetyLayer

__all__ = ["LOCAL_PI_NAME", "LocalPI", "SITE_TUNING", "SafetyLayer", "SimulatedPlant"]
