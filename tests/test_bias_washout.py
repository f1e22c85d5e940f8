"""The output bias at a detected repair: it washes out over the model's memory instead of
being held over the whole horizon (control.estimation.OutputBias), and the distributed
controller starts that washout when it returns to the normal state."""

from __future__ import annotations

import numpy as np
import pytest

from dwqc_cli.control.estimation import OutputBias

from test_dssrfmpc import BOOSTERS, NODES, NORMAL, _model, _run


def _fed(offsets: dict[int, float], K: int, leave_at: int, return_at: int):
    """An estimator on the synthetic normal model, fed measurements = model + offset(k)."""
    m = _model(NORMAL, "normal")
    est = OutputBias(m, list(NODES), gain=1.0)
    u = np.full((K + 1, len(BOOSTERS)), 0.3)
    y_model = m.simulate(u)
    for k in range(K + 1):
        est.update(k, u[:k], y_model[k] + offsets.get(k, 0.01))
        if k == leave_at:
            est.leave()
        if k == return_at:
            est.returned(k)
    return m, est


def test_bias_after_a_repair_goes_from_the_residual_to_the_pre_fault_estimate():
    # steady mismatch 0.01 mg/L; the fault's water gives 0.10 from step 40 to the repair at
    # 60 and a transient after it; the controller assessed the fault at 41, the repair at 61
    off = {k: 0.10 for k in range(40, 62)}
    m, est = _fed(off, 61, leave_at=41, return_at=61)
    H = 12
    prof = est.at(61, H)
    assert prof.shape == (H, m.n_outputs)
    assert np.allclose(prof[0], est.value)                      # now: the measured residual
    assert np.allclose(est.value, 0.10)
    assert np.allclose(prof[-1], 0.01)                          # beyond every node's memory
    assert np.all(np.diff(prof, axis=0) <= 1e-12)               # decays, never overshoots
    # per node: the washout ends with the node's longest delay (+1 step)
    i = NODES.index("3")
    L = int(est.memory[i])
    assert 2 <= L < H
    assert prof[L, i] == pytest.approx(0.01) and prof[L - 1, i] > 0.01 + 1e-6


def test_no_washout_without_a_return_and_it_ends_after_the_memory():
    m, est = _fed({k: 0.10 for k in range(40, 80)}, 79, leave_at=41, return_at=-1)
    assert est.at(79, 12).shape == (m.n_outputs,)              # held: fault still in force
    m, est = _fed({}, 80, leave_at=41, return_at=61)
    assert est.at(61, 12).ndim == 2
    assert est.at(61 + int(est.memory.max()), 12).shape == (m.n_outputs,)   # over


def test_distributed_controller_starts_the_washout_at_the_detected_repair():
    ctrl, _, _ = _run("pipe17_break", hours=12.5, switching={"mode": "soft"})
    # pipe 17 repaired at 12:00, assessed one control step later (oracle, delay 1)
    assert ctrl.estimators[frozenset()].returns == [12 * 12 + 1]
    assert ctrl.estimators[frozenset({"pipe17"})].returns == []
