"""Hydraulics alone (no quality), with a given set of plant faults held on or switched in time.

Used by the partition stage to predict the hydraulics of each operational state. Each hydraulic
step k holds for ``[times[k], times[k] + durations[k])``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import epanet.toolkit as en

from dwqc_cli.config.models import Scenario
from dwqc_cli.errors import PlantError
from dwqc_cli.plant._toolkit import ArrayReader, call, open_project
from dwqc_cli.plant.epanet_plant import align_time_steps, apply_demand_model, apply_quality
from dwqc_cli.plant.faults import FaultSwitch, PlantFault
from dwqc_cli.plant.network import Network, read_network


@dataclass(frozen=True)
class HydraulicRecord:
    """EPANET hydraulics per hydraulic step. Flows in flow units (sign: + from start to end
    node), velocity ft/s or m/s, heads and pressures in ft/psi or m, tank volume ft^3 or m^3."""

    times: np.ndarray        # (T,) s
    durations: np.ndarray    # (T,) s
    flow: np.ndarray         # (T, L)
    velocity: np.ndarray     # (T, L)
    status: np.ndarray       # (T, L) 0 closed, 1 open
    head: np.ndarray         # (T, N)
    pressure: np.ndarray     # (T, N)
    demand: np.ndarray       # (T, N) (+ = withdrawal; reservoirs/tanks: - = supplying)
    tank_volume: np.ndarray  # (T, N) NaN for non-tanks
    warnings: tuple[str, ...] = ()

    def at(self, t: float) -> int:
        """Index of the hydraulic step holding at time ``t`` s."""
        return int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 1))


def simulate_hydraulics(inp: str | Path, faults: list[PlantFault], *, duration_s: float,
                        control_step_s: float, scenario: Scenario | None = None,
                        network: Network | None = None, hold: bool = False) -> HydraulicRecord:
    """Run EPANET hydraulics for ``duration_s``.

    ``hold`` True keeps every fault in ``faults`` on for the whole run (an operational state);
    False switches each one at its own ``start``/``end``."""
    net = network or read_network(inp)
    if hold:
        faults = [f.model_copy(update={"start": 0.0, "end": None}) for f in faults]
    with open_project(net.path) as ph:
        align_time_steps(ph, net, duration_s, control_step_s)
        if scenario is not None:
            apply_quality(ph, net, scenario.quality, False)
            apply_demand_model(ph, scenario.hydraulics)
        switch = FaultSwitch(ph, net, faults)
        nodes = ArrayReader(ph, net.n_nodes, nodes=True)
        links = ArrayReader(ph, net.n_links, nodes=False)
        tanks = np.array([t == "tank" for t in net.node_types])
        rec: dict[str, list[np.ndarray]] = {k: [] for k in
                                            ("flow", "velocity", "status", "head", "pressure",
                                             "demand", "tank_volume")}
        times, durs, warns = [], [], []
        call(en.openH, ph, what="opening hydraulics")
        call(en.initH, ph, 0, what="initialising hydraulics")
        t = 0.0
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            while True:
                switch.update(t)
                try:
                    en.runH(ph)
                except Warning as exc:
                    if len(warns) < 50:
                        warns.append(f"t={t:g} s: EPANET warning ({exc})")
                except Exception as exc:  # noqa: BLE001
                    on = [f.id for f, v in zip(switch.faults, switch.on.values()) if v]
                    err = PlantError(
                        f"EPANET cannot balance the hydraulics at t={t:g} s with faults "
                        f"{on or 'none'}: {exc}",
                        fix="this fault combination disconnects or overloads the network")
                    err.at_s = float(t)          # where the hydraulics stopped, s
                    raise err from None
                times.append(t)
                rec["flow"].append(links(en.FLOW))
                rec["velocity"].append(links(en.VELOCITY))
                rec["status"].append(links(en.STATUS))
                rec["head"].append(nodes(en.HEAD))
                rec["pressure"].append(nodes(en.PRESSURE))
                rec["demand"].append(nodes(en.DEMAND))
                vol = nodes(en.TANKVOLUME) if tanks.any() else np.zeros(net.n_nodes)
                vol[~tanks] = np.nan
                rec["tank_volume"].append(vol)
                tstep = call(en.nextH, ph, what="advancing hydraulics", at=t)
                if not tstep or tstep <= 0:
                    durs.append(max(duration_s - t, 0.0))
                    break
                durs.append(float(tstep))
                t += float(tstep)
        en.closeH(ph)
    return HydraulicRecord(times=np.array(times), durations=np.array(durs),
                           **{k: np.array(v) for k, v in rec.items()}, warnings=tuple(warns))
