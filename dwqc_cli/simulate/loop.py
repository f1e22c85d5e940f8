"""Closed loop: measurements at t_k -> controller.make_step -> plant.step -> t_k+1."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from dwqc_cli.config.models import Scenario
from dwqc_cli.control.base import Controller
from dwqc_cli.control.safety import resolve_safety_zone
from dwqc_cli.plant import EpanetPlant, Network
from dwqc_cli.plant.responses import recorded_nodes


@dataclass
class RunRecord:
    """Everything a run recorded, per control time ``times`` (s) — shape (K+1, ...).

    chlorine/chlorine_measured: monitored nodes, mg/L; injection: boosters (value applied over
    the step *starting* at that time), mg/L; node_quality: recorded nodes, mg/L; flow: links, in
    the network's flow units; pressure: nodes, psi or m."""

    scenario: Scenario
    network: Network
    times: np.ndarray
    chlorine: np.ndarray
    chlorine_measured: np.ndarray
    injection: np.ndarray
    node_quality: np.ndarray
    quality_nodes: tuple[str, ...]
    flow: np.ndarray
    pressure: np.ndarray
    injected_kg: np.ndarray
    fault_events: list[tuple[float, str, str]]
    warnings: list[str]
    step_seconds: np.ndarray
    controller_stats: dict = field(default_factory=dict)
    wall_s: float = 0.0
    safety_zone: dict = field(default_factory=dict)   # mg/L per monitored node: the run's
    #                                                   tightened band (KPIs, report)


def run_closed_loop(scenario: Scenario, network: Network, controller: Controller,
                    progress: Callable[[int, int], None] | None = None,
                    safety_zone: dict[str, float] | None = None) -> RunRecord:
    """Run ``scenario`` on EPANET with ``controller`` in the loop; ``progress(k, K)`` per step.
    ``safety_zone`` (mg/L per monitored node, as the controller resolved it) is what the
    record's tightened-band KPIs use; without it the controller's, else the scenario's number
    (or the default)."""
    if safety_zone is None:
        safety_zone = getattr(controller, "safety_zone", None)
    default = resolve_safety_zone(scenario, None, network)[0]
    safety_zone = {**default, **(safety_zone or {})}
    t_wall = time.perf_counter()
    with EpanetPlant(scenario, network, drive_boosters=controller.drives_boosters) as plant:
        K = plant.n_steps
        qn = recorded_nodes(scenario, network)
        nb, nm = len(scenario.boosters), len(scenario.monitored)
        times = np.zeros(K + 1)
        chl = np.full((K + 1, nm), np.nan)
        chl_m = np.full((K + 1, nm), np.nan)
        inj = np.full((K + 1, nb), np.nan)
        nq = np.full((K + 1, len(qn)), np.nan)
        flow = np.full((K + 1, network.n_links), np.nan)
        pres = np.full((K + 1, network.n_nodes), np.nan)
        step_s = np.zeros(K)
        meas = plant.reset()
        k = 0
        while True:
            times[k] = meas.time_s
            chl[k], chl_m[k] = meas.chlorine_true, meas.chlorine
            nq[k] = meas.node_quality[qn]
            flow[k], pres[k] = meas.flow_true, meas.pressure_true
            if k >= K or plant.finished:
                inj[k] = inj[k - 1] if k > 0 else meas.injection
                break
            t0 = time.perf_counter()
            u = controller.make_step(meas.time_s, meas)
            step_s[k] = time.perf_counter() - t0
            meas = plant.step(u)
            inj[k] = meas.injection
            k += 1
            if progress is not None:
                progress(k, K)
        injected = plant.injected_mass_kg()
        n = k + 1
        record = RunRecord(
            scenario=scenario, network=network, times=times[:n], chlorine=chl[:n],
            chlorine_measured=chl_m[:n], injection=inj[:n], node_quality=nq[:n],
            quality_nodes=tuple(network.node_ids[i] for i in qn), flow=flow[:n], pressure=pres[:n],
            injected_kg=injected, fault_events=list(plant.switch.events),
            warnings=list(plant.warnings), step_seconds=step_s[:k],
            controller_stats=dict(getattr(controller, "stats", {}) or {}),
            safety_zone=dict(safety_zone))
    record.wall_s = time.perf_counter() - t_wall
    return record
