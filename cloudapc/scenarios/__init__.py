"""Embedded scenarios (TOML) and the scenario schema; the seed's case study is the default."""

from cloudapc.scenarios.schema import Scenario, ScenarioError, load_scenario, parse_scenario
from cloudapc.scenarios.settings import SelectorSettings, SiteSettings

__all__ = [
    "Scenario", "ScenarioError", "SelectorSettings", "SiteSettings", "load_scenario",
    "parse_scenario",
]
