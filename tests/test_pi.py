"""The PI baseline in closed loop against EPANET (no models needed): bounded, moving, in band."""

import textwrap
from pathlib import Path

import numpy as np

from dwqc_cli import api

ROOT = Path(__file__).resolve().parents[1]


def test_pi_closed_loop_on_benchmark(tmp_path):
    f = tmp_path / "pi.yaml"
    f.write_text(textwrap.dedent(f"""
        extends: {ROOT / 'scenarios' / 'normal_pi.yaml'}
        time: {{duration: 6h, control_step: 5 min}}
        evaluation: {{start: 2h, end: 6h}}
    """))
    res = api.simulate(f, tmp_path / "run", report=False)
    k = res.kpis
    assert k["controller"] == "pi"
    assert k["in_band_fraction_overall"] >= 0.95
    u = res.record.injection
    assert np.all(u >= -1e-9) and np.all(u <= 1.0 + 1e-9)
    assert np.ptp(u, axis=0).max() > 1e-3          # the PI acts
