"""What the plan's plant run and the model's own fit say about where the MPC may act.

:func:`plan_miss` / :func:`plan_drift`: the feedforward plan was played on the plant before the
run, so how far the identified model misses the plan's EPANET response, step by step, is
known; the closed loop's output bias measures the miss now, the drift how it moves along the
horizon. :func:`blind_nodes`: monitored nodes where the model's calibrated uncertainty is
wider than the band itself, so a QP cannot judge what a booster's move does there, and
:func:`pin_blind` the boosters that play the plan for them. :func:`repair_box`: after a
detected repair, while the output bias is the fault's water washing out, a booster stays
between the two values shown on the nominal plant. Units: chlorine mg/L (MASS boosters
mg/min); steps are control steps.
"""

from __future__ import annotations

import numpy as np

from dwqc_cli.config.models import Scenario
from dwqc_cli.control.cooperation import reach_of
from dwqc_cli.identify.model import StateModel


def plan_miss(scenario: Scenario, model: StateModel, plan, to_model: np.ndarray) -> np.ndarray:
    """The plan's EPANET chlorine minus the model's prediction of it.

    Parameters
    ----------
    scenario : Scenario
    model : StateModel
    plan : dwqc_cli.control.inputs.Plan
        Its ``y`` (K+1, M) and the model's inputs when it was played (``u_model``, else ``u``).
    to_model : (B,) int array
        Model column of each scenario booster.

    Returns
    -------
    (K+1, n_outputs) array, mg/L, model node order; 0 at nodes that are not monitored.
    """
    u = np.asarray(plan.u if plan.u_model is None else plan.u_model, float)
    um = np.zeros((len(u), model.n_inputs))
    um[:, to_model] = u
    ym = model.simulate(um)
    py = np.asarray(plan.y, float)
    n = min(len(ym), len(py))
    miss = np.zeros((n, model.n_outputs))
    for j, node in enumerate(scenario.monitored_ids):
        if node in model.nodes:
            r = model.nodes.index(node)
            miss[:, r] = py[:n, j] - ym[:n, r]
    return np.nan_to_num(miss)


def plan_drift(miss: np.ndarray, k0: int, H: int) -> np.ndarray:
    """How the model's miss of the plan changes over the horizon of step ``k0``: (H, n) with
    row i = miss(k0 + 1 + i) - miss(k0), mg/L (past the plan's end its last row holds).

    The output bias (measured minus predicted) says what the model misses now; the plan's
    EPANET run says how that miss moves along the plan (docs/control.md). The controllers add
    it to the bias until the first known fault.
    """
    idx = np.minimum(np.arange(k0 + 1, k0 + H + 1), miss.shape[0] - 1)
    return miss[idx] - miss[min(k0, miss.shape[0] - 1)]


def blind_nodes(scenario: Scenario, model: StateModel) -> dict[str, float]:
    """Monitored nodes the model cannot tell in band from out of band.

    Parameters
    ----------
    scenario : Scenario
    model : StateModel
        Its calibrated output-error bound (``output_error``, the interval's half-width on new
        inputs, held out from the fit) is what is read.

    Returns
    -------
    dict
        {node: mean output-error bound over the model's steps, mg/L} for each monitored node
        of the model whose bound is wider than the node's band (empty without the bound;
        docs/control.md).
    """
    oe = model.output_error
    if oe is None or oe.shape[0] < 2:
        return {}
    mean = np.asarray(oe, float)[1:].mean(axis=0)
    out = {}
    for n in scenario.monitored_ids:
        if n in model.nodes:
            b = scenario.band_of(n)
            e = float(mean[model.nodes.index(n)])
            if e > b.high - b.low:
                out[n] = e
    return out


def pin_blind(scenario: Scenario, model: StateModel, controls: dict, plan
              ) -> tuple[dict, dict, list[str]]:
    """The boosters whose water reaches a node the model cannot judge, taken off the QPs.

    Parameters
    ----------
    scenario : Scenario
    model : StateModel
        The fault-free state's model (:func:`blind_nodes` reads its bound).
    controls : dict
        {booster: monitored nodes it controls} (the partition's, on the model's nodes).
    plan : dwqc_cli.control.inputs.Plan or None
        Named in the warnings only (a pinned booster plays it, else its initial value).

    Returns
    -------
    kept : dict
        ``controls`` without the blind nodes and without the pinned boosters.
    pinned : dict
        {booster: the blind nodes it controls or its water reaches}: each plays the plan
        while the plan describes the plant (the controllers' fault-free state).
    warnings : list of str
        One line per pinned booster.
    """
    blind = blind_nodes(scenario, model)
    pinned = {b: sorted(n for n in set(controls.get(b, [])) | reach_of(model, (b,)) if n in blind)
              for b in scenario.booster_ids}
    pinned = {b: v for b, v in pinned.items() if v}
    kept = {b: [n for n in v if n not in blind] for b, v in controls.items() if b not in pinned}
    what = "plan" if plan is not None else "initial value"
    warns = [f"rfmpc: booster {b} plays the {what}: the model's uncertainty at node(s) "
             + ", ".join(f"{n} ({blind[n]:.2f} mg/L)" for n in v)
             + " is wider than their band (the MPC cannot judge its moves there)"
             for b, v in pinned.items()]
    return kept, pinned, warns


def repair_box(estimator, k0: int, u: np.ndarray, plan: np.ndarray | None,
               constant: np.ndarray) -> np.ndarray:
    """``u`` kept between the plan and the constant dose after a detected repair.

    Parameters
    ----------
    estimator : dwqc_cli.control.estimation.OutputBias
        The fault-free state's bias estimate: its ``returns`` (the steps the controller came
        back to that state) and ``memory`` (each output's longest delay + 1).
    k0 : int
        The control step.
    u : (B,) array
        The controller's values, scenario order.
    plan : (K, B) array or None
        The feedforward plan, scenario order (its last row holds past its end).
    constant : (B,) array
        Each booster's constant dose (its ``initial``).

    Returns
    -------
    (B,) array
        ``u`` clipped into [min(plan, constant), max(plan, constant)] from the last return for
        the model's longest memory; ``u`` itself (the same object) without a plan, a return,
        or after that memory. Both values were played on the nominal plant before the run; over that memory
        the output bias measures the fault's water still in the pipes and tanks, and a move
        beyond both rests on it (docs/control.md).
    """
    if plan is None or not estimator.returns:
        return u
    if k0 >= estimator.returns[-1] + int(estimator.memory.max(initial=1)):
        return u
    row = np.asarray(plan[min(k0, plan.shape[0] - 1)], float)
    return np.clip(u, np.minimum(row, constant), np.maximum(row, constant))
