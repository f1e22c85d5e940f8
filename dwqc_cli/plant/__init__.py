"""The plant adapter: the only subpackage that imports ``epanet.toolkit`` (owa-epanet)."""

from dwqc_cli.plant._toolkit import version as epanet_version
from dwqc_cli.plant.epanet_plant import (EpanetPlant, Measurements, plain_epanet_quality,
                                         plain_epanet_run_seconds)
from dwqc_cli.plant.hydraulic_run import HydraulicRecord, simulate_hydraulics
from dwqc_cli.plant.network import Network, file_sha256, quality_tolerance, read_network

__all__ = ["EpanetPlant", "HydraulicRecord", "Measurements", "Network", "epanet_version",
           "file_sha256", "plain_epanet_quality", "plain_epanet_run_seconds", "quality_tolerance",
           "read_network", "simulate_hydraulics"]
