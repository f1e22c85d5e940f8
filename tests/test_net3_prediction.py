"""Open-loop prediction of the identified Net3 model against EPANET (the RFMPC's 24 h horizon).

The controller predicts Y = free response + impulse-response terms x inputs over Hp = 24 h. On
Net3 the path kernel's transit times are off by a sample from EPANET's at many (node, step)
pairs; with excitation that changes every step such a term is estimated ~0 and its share of
the gain (0.2-0.3 at 111 / 189 / 199 / 241) went into the free response, which is right only at
the experiments' mean input level. With net3.yaml's bounds (0.1-0.5 mg/L; excitation at
0.425-0.5) the old model, held at a constant 0.3 mg/L, was biased by up to +0.044 mg/L (241) and
off by up to 0.17 mg/L (0.28 on a ladder over the bounds) within a horizon, so the MPC saw the
band leave its tightened limits although the plant did not. Identification now widens the
delays of the nodes whose leave-one-out residual that cuts (``Settings.widen_select``);
measured after the fix: max 0.083 (constant) / 0.082 (ladder) mg/L (isolated samples at pump /
tank switches), mean bias <= 0.005 mg/L. The thresholds (0.1 mg/L, 0.01 mg/L) sit between."""

from pathlib import Path

import numpy as np
import pytest

from dwqc_cli import api
from dwqc_cli.identify.experiments import _run_one

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "net3_rfmpc.yaml"
STARTS_H = (0, 6, 12, 18, 24)


@pytest.fixture(scope="module")
def setup():
    loaded, net = api.load_checked(SCENARIO)
    m = api.models_for(loaded, net)["normal"]
    sc = loaded.scenario
    K, dt = m.n_steps, m.control_step_s
    base = sc.model_copy(update={"time": sc.time.model_copy(update={"duration": K * dt})})
    base = base.model_copy(update={"uncertainty": base.uncertainty.model_copy(
        update={"demand": 0.0, "bulk": 0.0, "wall": 0.0})})
    bidx = np.array([net.node_index(b) for b in sc.booster_ids])
    midx = np.array([net.node_index(n) for n in sc.monitored_ids])
    lo = max(b.u_min for b in sc.boosters)
    hi = min(b.u_max for b in sc.boosters)
    ladder = lo + (hi - lo) * np.array([0.1, 0.35, 0.6, 0.85])[(np.arange(K) // 36) % 4]
    inputs = {"constant": np.full((K, m.n_inputs), 0.3),
              "ladder": np.repeat(ladder[:, None], m.n_inputs, axis=1)}
    runs = {name: _run_one((base, net, u)).quality for name, u in inputs.items()}
    return m, runs, bidx, midx


def _horizon_errors(m, q, bidx, midx):
    """[(H, N)] prediction errors over the 24 h horizon from each start, inputs = the measured
    outlets (EPANET's SETPOINT outlet is max(u, inflow))."""
    v = q[1:, bidx]
    H = int(round(24 * 3600 / m.control_step_s))
    out = []
    for h in STARTS_H:
        k0 = int(round(h * 3600 / m.control_step_s))
        Hk = min(H, m.n_steps - 1 - k0)
        G, f = m.prediction(k0, Hk, v[:k0])
        y = (G @ v[k0:k0 + Hk].reshape(-1) + f).reshape(Hk, -1)
        out.append(y - q[k0 + 1:k0 + Hk + 1][:, midx])
    return out


@pytest.mark.parametrize("inputs", ["constant", "ladder"])
def test_net3_open_loop_prediction_matches_epanet(setup, inputs):
    m, runs, bidx, midx = setup
    e = _horizon_errors(m, runs[inputs], bidx, midx)
    worst = np.max([np.abs(x).max(axis=0) for x in e], axis=0)
    bad = {n: round(float(x), 3) for n, x in zip(m.nodes, worst) if x > 0.1}
    assert not bad, f"max |prediction - EPANET| over 24 h horizons above 0.1 mg/L: {bad}"
    # no systematic offset (the old model: +0.039 / +0.044 mg/L at 111 / 241 at 0.3 mg/L)
    bias = np.concatenate(e).mean(axis=0)
    off = {n: round(float(x), 4) for n, x in zip(m.nodes, bias) if abs(x) > 0.01}
    assert not off, f"mean prediction bias above 0.01 mg/L: {off}"
