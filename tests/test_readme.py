"""The README's results reference is the truth about kpis.json, both ways: every key real runs
write is in the table, every key in the table is written by a real run, and the table's
*when* column says when (``always`` keys are in every run, conditional ones are missing from
at least one). The runs cover the main job (distributed RFMPC through a fault, with a
feedforward plan), decentralised RFMPC, the clairvoyant yardstick and a controller of your
own; each is a real run directory's kpis.json. Also: the README's one-command lines and the
test command ``.ci/run`` runs stay as they are."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
ROW = re.compile(r"^\| `([^`]+)` \| ([^|]+) \| ([^|]+) \| (.+) \|$")


def _reference() -> dict[str, str]:
    """key -> its *when* column, from the README's results reference (both tables)."""
    text = README.read_text()
    start = text.index("## Results reference: kpis.json")
    section = text[start:text.index("\n## ", start + 10)]
    rows = {}
    for line in section.splitlines():
        m = ROW.match(line.strip())
        if m:
            assert m.group(1) not in rows, f"{m.group(1)} twice in the README's table"
            assert m.group(2).strip() and m.group(4).strip(), f"{m.group(1)}: unit and meaning"
            rows[m.group(1)] = m.group(3).strip()
    return rows


class _Hold:
    """A controller of your own (no stats of its own): every booster at 0.3 mg/L."""

    def make_step(self, time_s, measurements):
        return np.full(2, 0.3)


OWN = """\
network: {inp}
name: own
time: {{duration: 3h, control_step: 5 min}}
band: [0.25, 0.35]
boosters:
  - {{node: 2, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}}
  - {{node: 5, type: SETPOINT, u_min: 0.0, u_max: 1.0, initial: 0.3}}
monitored: [3, 4, 6]
evaluation: {{start: 1h, end: 3h}}
controller: {{type: none}}
"""


@pytest.fixture(scope="module")
def real_kpis(tmp_path_factory) -> dict[str, dict]:
    from dwqc_cli import api

    tmp = tmp_path_factory.mktemp("kpis")
    sc = ROOT / "scenarios"
    runs = {
        "main job": (sc / "pipe17_break.yaml",
                     {"time.duration": "14h", "evaluation.start": "6h", "evaluation.end": "14h",
                      "controller.feedforward": "plant_schedule"}),
        "decentralized": (sc / "normal.yaml", {"time.duration": "8h", "evaluation.start": "2h",
                                               "evaluation.end": "8h"}),
        "clairvoyant": (sc / "normal_clairvoyant.yaml",
                        {"time.duration": "8h", "evaluation.start": "2h", "evaluation.end": "8h"}),
    }
    out = {}
    for name, (path, overrides) in runs.items():
        res = api.simulate(path, tmp / name.replace(" ", "_"), overrides=overrides, report=False)
        out[name] = json.loads((res.run_dir / "kpis.json").read_text())
    own = tmp / "own.yaml"
    own.write_text(OWN.format(inp=ROOT / "inp" / "thesis_benchmark.inp"))
    res = api.simulate(own, tmp / "own_run", report=False, controller=_Hold())
    out["own controller"] = json.loads((res.run_dir / "kpis.json").read_text())
    return out


def _paths(k: dict) -> set[str]:
    """Top-level keys, plus each block's keys (a block: a mapping not keyed by element ids)."""
    ids = {str(n) for n in k["band_mg_L"]} | set(k.get("chlorine_injected_kg_per_booster", {}))
    out = set(k)
    for key, value in k.items():
        if isinstance(value, dict) and value and not set(value) <= ids:
            out |= {f"{key}.{sub}" for sub in value}
    return out


def test_every_kpis_key_is_in_the_readme_and_every_readme_key_is_real(real_kpis):
    table = _reference()
    assert len(table) > 60
    seen = {name: _paths(k) for name, k in real_kpis.items()}
    for name, paths in seen.items():
        missing = sorted(paths - set(table))
        assert not missing, f"kpis.json keys of the {name} run missing from the README: {missing}"
    union = set().union(*seen.values())
    stale = sorted(set(table) - union)
    assert not stale, f"README documents keys no run writes: {stale}"
    for key, when in table.items():
        present = [name for name, paths in seen.items() if key in paths]
        if when == "always":
            assert len(present) == len(seen), f"{key}: 'always', but only in {present}"
        else:
            assert len(present) < len(seen), f"{key}: in every run, but 'when' says {when!r}"


def test_the_readme_keeps_its_one_command_lines_and_the_ci_test_command():
    text = README.read_text()
    setup = "python3 -m venv .venv && . .venv/bin/activate"
    assert (f"{setup} && pip install -e . && dwqc simulate --scenario "
            "scenarios/pipe17_break.yaml") in text
    assert f'{setup} && pip install -e ".[test]" && python -m pytest' in text
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()
    assert ci[-1] == "python -m pytest" and 'pip install --quiet -e ".[test]"' in "\n".join(ci)
    assert "## Running dwqc on a live network" in text          # the placeholder stays
