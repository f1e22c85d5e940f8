"""The Gymnasium environment: the scenario's EPANET plant, stepped by an agent, scored on the
same KPIs as a closed-loop run."""

from __future__ import annotations

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import dwqc_cli  # noqa: E402
from dwqc_cli.gym import DwqcEnv  # noqa: E402

from conftest import INP  # noqa: E402

SHORT = f"""\
network: {INP}
time: {{duration: 2h, control_step: 5 min}}
band: [0.2, 0.4]
boosters:
  - {{node: 2, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}}
  - {{node: 5, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}}
monitored: [3, 4, 6]
evaluation: {{start: 0, end: 2h}}
controller: {{type: constant}}
outputs: {{report: false}}
"""


@pytest.fixture
def env(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text(SHORT)
    e = DwqcEnv(p)
    yield e
    e.close()


def test_the_env_passes_gymnasiums_checker(env):
    check_env(env, skip_render_check=True)


def test_an_episode_at_constant_values_is_the_constant_run(env, tmp_path):
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs) and info["time_s"] == 0.0
    done, n = False, 0
    while not done:
        obs, reward, done, truncated, info = env.step(np.array([0.3, 0.3], dtype=np.float32))
        n += 1
        assert -1.0 <= reward <= 1.0 and not truncated
    assert n == 24 and info["time_s"] == 7200.0
    mine = env.kpis()
    ref = dwqc_cli.run(tmp_path / "s.yaml", baseline=False).kpis
    assert mine["in_band_fraction_overall"] == pytest.approx(ref["in_band_fraction_overall"])
    # (the action space is float32: 0.3 differs from the run's 0.3 by float32 rounding)
    assert mine["chlorine_injected_kg"] == pytest.approx(ref["chlorine_injected_kg"], rel=1e-6)
