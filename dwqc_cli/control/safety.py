"""The safety zone, resolved once per run (thesis 4.2: the band tightened by epsilon each side).

``controller.safety_zone`` is a number (mg/L, every node) or ``auto``: per node, the largest
half-width of the identified model's output interval (parameter and free-response boxes) at
the nominal inputs over the run: if the nominal prediction stays inside the band tightened by
this much, every model in the box stays inside the band. Capped at 40 % of the node's band
width, with a warning. Controllers without a safety zone (none, constant, PI) are judged on the
default tightening, so that every run's tightened-band KPI means the same thing.

The QPs, the feasible sets, the KPIs and the report all read what :func:`resolve_safety_zone`
returns; kpis.json records it per node (``safety_zone_mg_L``).
"""

from __future__ import annotations

import numpy as np

from dwqc_cli.config.models import DEFAULT_SAFETY_ZONE_MG_L, Scenario
from dwqc_cli.planning.values import initial_values

AUTO_CAP_SHARE = 0.4      # auto safety zone at most this share of the node's band width


def auto_safety_zone(model, nodes: list[int], u_nominal: np.ndarray,
                     band_width: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Per model output in ``nodes``: the model interval's largest half-width (mg/L) at the
    constant inputs ``u_nominal`` (model booster order), capped at ``AUTO_CAP_SHARE`` x
    ``band_width``; and a warning per capped node."""
    u = np.tile(u_nominal, (model.n_steps, 1))
    lo = model.simulate(u, "lo")[:, nodes]
    hi = model.simulate(u, "hi")[:, nodes]
    eps = np.max(np.abs(hi - lo), axis=0) / 2.0
    cap = AUTO_CAP_SHARE * band_width
    warns = [f"safety_zone auto: node {model.nodes[n]} model uncertainty {eps[i]:.3f} mg/L "
             f"exceeds {AUTO_CAP_SHARE:.0%} of its band; capped at {cap[i]:.3f} mg/L"
             for i, n in enumerate(nodes) if eps[i] > cap[i]]
    return np.minimum(eps, cap), warns


def resolve_safety_zone(scenario: Scenario, models: dict | None, network
                        ) -> tuple[dict[str, float], list[str]]:
    """{monitored node: safety zone in mg/L} and warnings. ``models`` ({state: StateModel},
    normal first) is needed only for ``auto``; a monitored node the normal model does not
    cover gets the default."""
    c = scenario.controller
    mon = scenario.monitored_ids
    value = getattr(c, "safety_zone", DEFAULT_SAFETY_ZONE_MG_L)
    if not isinstance(value, str):
        return {n: float(value) for n in mon}, []
    model = models.get("normal", next(iter(models.values()))) if models else None
    if model is None:
        return {n: DEFAULT_SAFETY_ZONE_MG_L for n in mon}, [
            "safety_zone auto needs identified models; the default "
            f"{DEFAULT_SAFETY_ZONE_MG_L:g} mg/L is used"]
    covered = [n for n in mon if n in model.nodes]
    idx = [model.nodes.index(n) for n in covered]
    width = np.array([scenario.band_of(n).high - scenario.band_of(n).low for n in covered])
    u_nom = np.zeros(model.n_inputs)
    for b, v in zip(scenario.booster_ids, initial_values(scenario, network)):
        if b in model.boosters:           # (a booster without a model is the factory's error)
            u_nom[model.boosters.index(b)] = v
    eps, warns = auto_safety_zone(model, idx, u_nom, width)
    out = {n: DEFAULT_SAFETY_ZONE_MG_L for n in mon}
    out.update({n: float(e) for n, e in zip(covered, eps)})
    missing = [n for n in mon if n not in covered]
    if missing:
        warns.append(f"safety_zone auto: node(s) {', '.join(missing)} are not in the model; "
                     f"the default {DEFAULT_SAFETY_ZONE_MG_L:g} mg/L is used there")
    return out, warns
