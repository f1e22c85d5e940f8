"""Scenario files: pydantic models, the YAML loader and checks against the network."""

from dwqc_cli.config.loader import LoadedScenario, dump_scenario, load_scenario
from dwqc_cli.config.models import Scenario

__all__ = ["LoadedScenario", "Scenario", "dump_scenario", "load_scenario"]
