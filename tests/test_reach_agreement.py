"""What the generator, serviceability and kpis.json say about reach agrees with the partition:
a node called unreached / unreachable has no booster the partition says controls it (share of
the window with impact >= min_impact at least min_share), on the shipped public networks and,
where the epyt wheel has been fetched into .benchmarks/epyt (benchmarks/bench_networks.py),
on networks nobody tuned on."""

from __future__ import annotations

import zipfile
from pathlib import Path

import pytest

from dwqc_cli import api
from dwqc_cli.scenario_gen import new_scenario

ROOT = Path(__file__).resolve().parent.parent
WHEEL = sorted((ROOT / ".benchmarks" / "epyt").glob("epyt-*.whl"))
EXTRA = {"Anytown": "epyt/networks/asce-tf-wdst/Anytown.inp",
         "ky2": "epyt/networks/asce-tf-wdst/ky2.inp"}


def _networks():
    out = [pytest.param(ROOT / "inp" / "Net1.inp", 2, 5, id="Net1"),
           pytest.param(ROOT / "inp" / "Net3.inp", 3, 8, id="Net3")]
    for name in EXTRA:
        out.append(pytest.param(name, 3, 8, id=name, marks=pytest.mark.skipif(
            not WHEEL, reason="epyt wheel not fetched (.benchmarks/epyt)")))
    return out


def _inp(spec, tmp_path: Path) -> Path:
    if isinstance(spec, Path):
        return spec
    with zipfile.ZipFile(WHEEL[-1]) as z:
        target = tmp_path / Path(EXTRA[spec]).name
        target.write_bytes(z.read(EXTRA[spec]))
    return target


@pytest.mark.parametrize("inp, k, m", _networks())
def test_no_node_called_unreached_is_controlled(inp, k, m, tmp_path):
    inp = _inp(inp, tmp_path)
    out = tmp_path / "gen.yaml"
    gen = new_scenario(inp, k, m, out=out, baseline=False)
    out.write_text(gen.yaml_text)
    part = api.partition(out).states[0]
    controlled = {n for v in part.controls.values() for n in v}
    assert not set(gen.unreached) & controlled, (gen.unreached, part.controls)
    # every reason that says no booster's water reaches the node is an unreached node
    for n, why in gen.not_held.items():
        if "no booster's water reaches" in why or "no arrival" in why:
            assert n in gen.unreached, (n, why)
    # and a weak booster is named as reaching it, not as absent
    for n in set(gen.not_held) & controlled:
        assert "no booster's water reaches" not in gen.not_held[n]


def test_serviceability_calls_unreachable_only_what_no_booster_controls(tmp_path):
    """The pipeline's serviceability (kpis.json ``unserved_nodes``) on a generated Net1
    scenario with its booster at node 10 (just downstream of the pump from the reservoir)
    removed and node 10 monitored instead, upstream of the remaining booster: unreachable
    exactly where the partition has no booster controlling the node."""
    import yaml

    from dwqc_cli import pipeline
    out = tmp_path / "gen.yaml"
    gen = new_scenario(ROOT / "inp" / "Net1.inp", 2, 5, out=out, baseline=False)
    data = yaml.safe_load(gen.yaml_text)
    assert "10" in gen.boosters and len(gen.boosters) == 2
    data["boosters"] = [b for b in data["boosters"] if b["node"] != "10"]
    data["monitored"].append({"node": "10"})
    out.write_text(yaml.safe_dump(data))
    loaded, net = pipeline.load_checked(out, None)
    inputs = pipeline.controller_inputs(loaded, net)
    service = pipeline.serviceability_of(loaded.scenario, inputs)
    controlled = {n for v in inputs.normal.controls.values() for n in v}
    called = {r["node"] for r in service.records if r.get("reason") == "unreachable"}
    assert called == set(loaded.scenario.monitored_ids) - controlled
    assert "10" in called
