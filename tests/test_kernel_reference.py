"""The path kernel's sparse-product propagation gives the terms of the original propagation
(every G_j row kept, duplicates summed by sorting: tests/_kernel_reference.py), on the benchmark's
normal and pipe-17 break states, with FLOWPACED and MASS boosters, and on Net3 (tanks, pumps,
long transit lags) -- the same terms, coefficients within 1e-7 (the same-level closure sums its
powers by repeated squaring, the reference one power at a time: another order of sums, and
another point where entries below the 1e-6 prune drop); and its store holds only the rows later
levels still read."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import dwqc_cli.partition.kernel as kernel
import dwqc_cli.partition.sparse_dp as sparse_dp
from dwqc_cli.config import load_scenario
from dwqc_cli.hydraulics import operational_states
from dwqc_cli.partition import path_kernel
from dwqc_cli.plant import read_network

from _kernel_reference import propagate as reference_propagate

SC = Path(__file__).resolve().parent.parent / "scenarios"


def _both(monkeypatch, *args, **kw):
    new = path_kernel(*args, **kw)
    with monkeypatch.context() as m:
        m.setattr(kernel, "propagate", reference_propagate)
        ref = path_kernel(*args, **kw)
    return new, ref


def _same(new, ref):
    for which in ("terms", "inflow"):
        a, b = getattr(new, which), getattr(ref, which)
        assert len(a) == len(b) > 0, which
        for f in ("b", "row", "inj_step", "d"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), (which, f)
        assert np.abs(a.coef - b.coef).max() <= 1e-7, which


@pytest.fixture(scope="module")
def bench():
    loaded = load_scenario(SC / "pipe17_break.yaml")
    net = read_network(loaded.scenario.network)
    return loaded.scenario, net, operational_states(loaded, net)


@pytest.mark.parametrize("state", ["normal", "pipe17"])
def test_benchmark_states(bench, state, monkeypatch):
    sc, net, states = bench
    st = next(s for s in states if s.name == state)
    _same(*_both(monkeypatch, net, st, sc.boosters, sc.monitored_ids, tau_s=60))


def test_flowpaced_and_mass_boosters(bench, monkeypatch):
    sc, net, states = bench
    ids = [b.node for b in sc.boosters]
    types = ["FLOWPACED", "MASS"] + ["SETPOINT"] * (len(ids) - 2)
    _same(*_both(monkeypatch, net, states[0], ids, sc.monitored_ids, booster_types=types))


def test_net3(monkeypatch):
    loaded = load_scenario(SC / "net3.yaml")
    net = read_network(loaded.scenario.network)
    st = operational_states(loaded, net)[0]
    _same(*_both(monkeypatch, net, st, loaded.scenario.boosters, loaded.scenario.monitored_ids))


def test_store_keeps_only_rows_still_read(bench, monkeypatch):
    """Net3-like long lags aside, most rows are read by a few later levels only: the store's
    peak holds far fewer entries than all levels together."""
    sc, net, states = bench
    seen = {"total": 0, "peak": 0}
    append = sparse_dp.Store.append

    def spy(self, j, g):
        append(self, j, g)
        seen["total"] += int(g[0][-1])
        seen["peak"] = max(seen["peak"], self.size)
    monkeypatch.setattr(sparse_dp.Store, "append", spy)
    path_kernel(net, states[0], sc.boosters, sc.monitored_ids, tau_s=60)
    assert seen["total"] > 0 and seen["peak"] < 0.5 * seen["total"], seen


def test_public_scipy_product_route(bench, monkeypatch):
    """Without scipy's compiled product and sum the kernel falls back on the public ones: same
    terms."""
    sc, net, states = bench
    ref = path_kernel(net, states[0], sc.boosters, sc.monitored_ids, tau_s=60)
    monkeypatch.setattr(sparse_dp, "_csr_matmat", None)
    monkeypatch.setattr(sparse_dp, "_csr_plus_csr", None)
    _same(path_kernel(net, states[0], sc.boosters, sc.monitored_ids, tau_s=60), ref)


def test_only_rows_the_samples_read_are_propagated(monkeypatch):
    """Rows of G that lead to no sampled row are dropped before the DP (Net3: most of the
    network lies downstream of the boosters but upstream of no monitored node); the terms stay
    those of the reference, which keeps every row."""
    loaded = load_scenario(SC / "net3.yaml")
    net = read_network(loaded.scenario.network)
    st = operational_states(loaded, net)[0]
    seen = {}
    needed = kernel.needed_rows

    def spy(*a, **kw):
        out = needed(*a, **kw)
        seen["share"] = float(out[1:].mean())
        return out
    monkeypatch.setattr(kernel, "needed_rows", spy)
    _same(*_both(monkeypatch, net, st, loaded.scenario.boosters, loaded.scenario.monitored_ids))
    assert 0.0 < seen["share"] < 0.8, seen


def test_only_links_upstream_of_the_rows_are_tracked(monkeypatch):
    """The kernel tracks transit only through links whose water can reach a monitored node or
    a booster (:func:`upstream_links`); tracking every link gives the same terms, bit for
    bit."""
    import dwqc_cli.partition.tracking as tracking
    loaded = load_scenario(SC / "net3.yaml")
    net = read_network(loaded.scenario.network)
    st = operational_states(loaded, net)[0]
    sc = loaded.scenario
    marked = tracking.upstream_links(net, st, list(sc.monitored_ids) + [b.node for b in sc.boosters])
    new = path_kernel(net, st, sc.boosters, sc.monitored_ids)
    with monkeypatch.context() as m:
        m.setattr(tracking, "upstream_links", lambda network, *a: np.ones(network.n_links, bool))
        ref = path_kernel(net, st, sc.boosters, sc.monitored_ids)
    for which in ("terms", "inflow"):
        for f in ("b", "row", "inj_step", "d", "coef"):
            assert np.array_equal(getattr(getattr(new, which), f),
                                  getattr(getattr(ref, which), f)), (which, f)
    assert 0.5 < marked.mean() < 0.95, marked.mean()     # Net3: 87 % of its links
