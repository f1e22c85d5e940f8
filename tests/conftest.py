"""Shared fixtures: paths of the shipped network and scenarios, a scenario-writing helper."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
INP = ROOT / "inp" / "thesis_benchmark.inp"
SCENARIOS = ROOT / "scenarios"
REFERENCE_INP = ROOT.parent / "shared" / "reference" / "thesis_benchmark.inp"


@pytest.fixture
def write_scenario(tmp_path):
    """Write a scenario YAML into tmp_path (network path relative to it) and return its path."""

    def _write(body: str, name: str = "s.yaml", inp: Path = INP) -> Path:
        text = textwrap.dedent(body).replace("{INP}", str(inp))
        path = tmp_path / name
        path.write_text(text)
        return path

    return _write
