"""The governor (control/governor.py): a booster goes back to its constant dose when the run's
record says the MPC pushes the nodes the constant held on the nominal plant out of band, node for
node more than it gains where the constant did not hold, for a hold that doubles, and only then;
every fallback recorded."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from dwqc_cli.config.models import Governor
from dwqc_cli.control.governor import Governed

DT = 300.0


class Fixed:
    """An 'MPC' that asks for fixed values."""

    def __init__(self, u):
        self.u = np.asarray(u, float)
        self.stats = {"mine": 1}
        self.calls = 0

    def make_step(self, time_s, measurements):
        self.calls += 1
        return self.u.copy()


def _governed(u, settings=None, const_held="all", nodes_of=([0], [1])):
    inner = Fixed(u)
    held = np.ones((200, 2), bool) if isinstance(const_held, str) else const_held
    g = Governed(inner, constant=np.array([0.3, 0.3]), nodes_of=[list(n) for n in nodes_of],
                 low=np.array([0.2, 0.2]), high=np.array([0.4, 0.4]),
                 settings=settings or Governor(window=3600, window_after_fault=3600,
                                               share=0.75, hold=1800, max_hold=7200),
                 dt=DT, boosters=["A", "B"], const_held=held)
    return g, inner


def _run(g, ys):
    out = []
    for k, y in enumerate(ys):
        out.append(g.make_step(k * DT, SimpleNamespace(chlorine=np.asarray(y, float))))
    return np.array(out)


def test_overdosing_into_the_band_top_falls_back_for_the_hold_then_resumes():
    g, inner = _governed([0.6, 0.6])
    ys = [[0.45, 0.3]] * 40            # node 0 above the band, node 1 in band
    u = _run(g, ys)
    # 12 steps (1 h) of harm fill the window: booster A falls back at step 11 for 6 steps
    assert np.all(u[:11, 0] == 0.6) and np.all(u[11:17, 0] == 0.3) and u[17, 0] == 0.6
    assert np.all(u[:, 1] == 0.6)      # B's node is in band: B is never touched
    f = g.summary(["n0", "n1"])["fallbacks"]
    assert f[0] == {"booster": "A", "start_s": 11 * DT, "end_s": 17 * DT, "side": "above",
                    "nodes": ["n0"], "constant": 0.3, "evidence": "nominal"}
    # the next fallback holds twice as long, up to max_hold
    assert f[1]["end_s"] - f[1]["start_s"] == 12 * DT
    assert inner.calls == 40 and g.stats == {"mine": 1}      # the MPC kept running


def test_no_fallback_where_the_mpc_pushes_the_right_way_or_the_record_is_mixed():
    # above the band while the MPC doses *less* than the constant: it is not the MPC's harm
    g, _ = _governed([0.1, 0.3])
    u = _run(g, [[0.45, 0.45]] * 40)
    assert np.all(u[:, 0] == 0.1) and not g.fallbacks
    # out of band on the MPC's side but only half of the time: below the share
    g, _ = _governed([0.6, 0.6])
    u = _run(g, [[0.45 if k % 2 else 0.3, 0.3] for k in range(40)])
    assert np.all(u[:, 0] == 0.6) and not g.fallbacks
    # a sensor dropout (NaN) is no evidence
    g, _ = _governed([0.6, 0.6])
    _run(g, [[np.nan, 0.3]] * 40)
    assert not g.fallbacks


def test_no_fallback_without_evidence_that_the_constant_does_better():
    # no nominal constant run (no feedforward plan): the governor only watches
    g, _ = _governed([0.6, 0.6], const_held=None)
    u = _run(g, [[0.45, 0.3]] * 40)
    assert np.all(u[:, 0] == 0.6) and not g.fallbacks
    # the constant did not hold the node either at those times
    held = np.ones((200, 2), bool)
    held[:, 0] = False
    g, _ = _governed([0.6, 0.6], const_held=held)
    _run(g, [[0.45, 0.3]] * 40)
    assert not g.fallbacks
    # a trade-off: the booster's other node is below the band while this one is above
    g, _ = _governed([0.6, 0.6], nodes_of=([0, 1], [1]))
    _run(g, [[0.45, 0.15]] * 40)
    assert not [f for f in g.fallbacks if f["booster"] == "A"]


def test_no_fallback_while_a_fault_is_known():
    """The evidence is the nominal plant's: while the controller's fault management knows of a
    fault, the record does not count; nor after it without a model to weigh the constant."""
    g, inner = _governed([0.6, 0.6])
    inner.supervisor = SimpleNamespace(known=frozenset({"pipe17"}))
    _run(g, [[0.45, 0.3]] * 40)
    assert not g.fallbacks
    inner.supervisor.known = frozenset()
    _run(g, [[0.45, 0.3]] * 40)
    assert not g.fallbacks          # no held_response: nothing says the constant does better


class Faulted(Fixed):
    """An MPC whose fault management knew of a fault for the first ``known_steps`` steps and
    whose model says holding a booster at its constant changes the chlorine by ``dy``."""

    def __init__(self, u, dy, known_steps=10):
        super().__init__(u)
        self.dy = np.asarray(dy, float)
        self.supervisor = SimpleNamespace(known=frozenset({"break"}))
        self.known_steps = known_steps
        self.asked = []

    def make_step(self, time_s, measurements):
        if self.calls >= self.known_steps:
            self.supervisor.known = frozenset()
        return super().make_step(time_s, measurements)

    def held_response(self, k, b, value):
        self.asked.append((k, b, value))
        return self.dy


def _after_fault(u, dy, ys, nodes_of=([0], [1]), known_steps=10, settings=None):
    g, _ = _governed(u, const_held=np.zeros((200, 2), bool), nodes_of=nodes_of,
                     settings=settings)
    g.inner = Faulted(u, dy, known_steps)
    _run(g, ys)
    return g


def test_after_a_repair_the_models_estimate_of_the_constant_is_the_evidence():
    """After a known fault the nominal plant's constant run (here: it held nothing) is stale;
    the measurements plus the model's change under the constant are the evidence."""
    g = _after_fault([0.6, 0.6], [-0.1, 0.0], [[0.45, 0.3]] * 40)
    f = [x for x in g.fallbacks if x["booster"] == "A"]
    # 10 steps in the fault count nothing; the window then fills with 9 harmful steps (3/4 of
    # 12) after it: A falls back at step 18 on the model's evidence
    assert f and f[0]["start_s"] == 18 * DT and f[0]["evidence"] == "model"
    assert not [x for x in g.fallbacks if x["booster"] == "B"]   # B's node is in band
    assert g.inner.asked[0] == (10, 0, 0.3)
    from dwqc_cli.results.story import timeline
    rows = timeline({"governor": g.summary(["n0", "n1"])})
    assert rows[0] == (18 * DT / 3600, "booster A back on its constant dose 0.3 until 02:00: "
                       "after the fault, its model put more of node(s) n0 in band at the "
                       "constant than the MPC's higher dose held")


def test_after_a_fault_the_record_is_judged_over_the_shorter_window():
    """``window_after_fault`` (here 30 min, 6 steps, against a 2 h window): 5 harmful steps
    after the fault (3/4 of 6, rounded up) are enough."""
    st = Governor(window=7200, window_after_fault=1800, share=0.75, hold=1800, max_hold=7200)
    g = _after_fault([0.6, 0.6], [-0.1, 0.0], [[0.45, 0.3]] * 40, settings=st)
    assert g.fallbacks[0]["start_s"] == 14 * DT and g.fallbacks[0]["evidence"] == "model"


def test_after_a_repair_a_trade_off_is_weighed_not_excused():
    """One node above and one below: the constant counts when the model says it puts more of
    the booster's nodes in band, and does not when it puts none back."""
    g = _after_fault([0.6, 0.6], [-0.1, -0.01], [[0.45, 0.15]] * 40, nodes_of=([0, 1], [1]))
    assert [x for x in g.fallbacks if x["booster"] == "A"]
    g = _after_fault([0.6, 0.6], [-0.02, -0.01], [[0.45, 0.15]] * 40, nodes_of=([0, 1], [1]))
    assert not [x for x in g.fallbacks if x["booster"] == "A"]


def test_underdosing_below_the_band_falls_back_too():
    g, _ = _governed([0.05, 0.3])
    u = _run(g, [[0.15, 0.3]] * 13)
    assert u[11, 0] == 0.3 and g.fallbacks[0]["side"] == "below"


def test_the_thesis_benchmark_never_needs_it():
    """On the benchmark's main job the MPC holds the band: the governor stays silent and the
    kpis say so."""
    from pathlib import Path

    from dwqc_cli import api
    root = Path(__file__).resolve().parent.parent
    r = api.run(root / "scenarios" / "pipe17_break.yaml", baseline=False)
    gov = r.kpis["governor"]
    assert gov["enabled"] and gov["fallbacks"] == []
    assert set(gov["steps_on_constant"].values()) == {0}


def test_the_report_timeline_names_each_fallback():
    from dwqc_cli.results.story import timeline
    g, _ = _governed([0.6, 0.6])
    _run(g, [[0.45, 0.3]] * 13)
    rows = timeline({"governor": g.summary(["n0", "n1"])})
    assert rows == [(11 * DT / 3600, "booster A back on its constant dose 0.3 until 01:25: the "
                                     "MPC had kept node(s) n0 above the band")]


def test_the_models_estimate_of_the_constant_is_what_epanet_does():
    """The evidence after a repair, on EPANET: a run that moves booster b (measured), plus
    :meth:`RFMPC.held_response` for b at its constant, is close to the run of the same schedule
    with b at its constant: much closer than the measured run is."""
    from pathlib import Path

    from dwqc_cli import pipeline
    from dwqc_cli.control import build_controller
    from dwqc_cli.plant.responses import run_schedule
    root = Path(__file__).resolve().parent.parent
    loaded, net = pipeline.load_checked(root / "scenarios" / "normal_centralized.yaml")
    sc = loaded.scenario
    ctrl = build_controller(sc, net, pipeline.controller_inputs(loaded, net))
    rf = getattr(ctrl, "inner", ctrl)
    c = np.array([b.initial for b in sc.boosters], dtype=float)
    K = int(round(float(sc.time.duration) / float(sc.time.control_step)))
    t = np.arange(K)
    # the booster the model says reaches the most
    n_terms = np.bincount(rf.model.terms.b, minlength=rf.model.n_inputs)
    b = int(np.argmax(n_terms[rf.to_scenario]))
    moved = np.tile(c, (K, 1))       # booster b 0.15 mg/L above its constant half the time
    moved[:, b] = np.minimum(c[b] + 0.15 * (np.sin(2 * np.pi * t / 48.0) > 0),
                             sc.boosters[b].u_max)
    a, h = run_schedule(sc, net, moved), run_schedule(sc, net, c[None, :])
    bidx = [net.node_index(x) for x in sc.booster_ids]
    est, diff = [], []
    for k in range(1, len(a.chlorine)):
        q = np.zeros(net.n_nodes)
        q[bidx] = a.outlet[k]
        rf.observe(k, SimpleNamespace(injection=a.applied[k - 1], chlorine=a.chlorine[k],
                                      node_quality=q))
        if k >= K // 4:                          # past the first arrivals
            est.append(a.chlorine[k] + rf.held_response(k, b, float(c[b])) - h.chlorine[k])
            diff.append(a.chlorine[k] - h.chlorine[k])
    est, diff = np.array(est), np.array(diff)
    rms = lambda x: float(np.sqrt(np.nanmean(x ** 2)))  # noqa: E731
    assert rms(diff) > 0.01                   # the swing reaches the monitored nodes
    assert rms(est) < 0.1 * rms(diff)        # 0.002 against 0.037 mg/L on the benchmark


def test_the_estimate_follows_a_booster_through_the_setpoint_boosters_it_feeds(tmp_path):
    """Generated Net3: a SETPOINT booster that passes its inflow (outlet = inflow, above its
    set-point) hands on the water of the booster upstream; the model's inputs are outlets, so
    only the identified inflow terms carry the upstream booster's change to the nodes behind it.
    With them the estimate of holding the upstream booster matches EPANET; without, it misses
    those nodes entirely."""
    from pathlib import Path

    from dwqc_cli import api, pipeline
    from dwqc_cli.control import build_controller
    from dwqc_cli.control.cooperation import inflow_reach
    from dwqc_cli.plant.responses import run_schedule
    root = Path(__file__).resolve().parent.parent
    path = tmp_path / "net3.yaml"
    api.scenario_new(root / "inp" / "Net3.inp", 4, 10, path, controller="rfmpc", duration_h=36)
    loaded, net = pipeline.load_checked(path)
    sc = loaded.scenario
    rf = getattr(build_controller(sc, net, pipeline.controller_inputs(loaded, net)), "inner")
    rf = getattr(rf, "normal", rf)
    m = rf.model
    c = np.array([x.initial for x in sc.boosters], dtype=float)
    h = run_schedule(sc, net, c[None, :])
    passes = dict(zip(sc.booster_ids, (h.outlet[1:] > c + 1e-3).mean(axis=0)))
    # a booster feeding a SETPOINT one that passes its inflow most of the time
    b_id, down = next((b, d) for b in sc.booster_ids
                      for d in inflow_reach(m, (b,), 0.3) if passes[d] > 0.5)
    b = sc.booster_ids.index(b_id)
    K = int(round(float(sc.time.duration) / float(sc.time.control_step)))
    moved = np.tile(c, (K, 1))
    moved[:, b] = np.minimum(c[b] + 0.1 * (np.sin(2 * np.pi * np.arange(K) / 48.0) > 0),
                             sc.boosters[b].u_max)
    a = run_schedule(sc, net, moved)
    bidx = [net.node_index(x) for x in sc.booster_ids]
    est, flat, diff = [], [], []
    for k in range(1, len(a.chlorine) - 1):
        q = np.zeros(net.n_nodes)
        q[bidx] = a.outlet[k]
        rf.observe(k, SimpleNamespace(injection=a.applied[k - 1], chlorine=a.chlorine[k],
                                      node_quality=q))
        if k >= K // 4:
            est.append(a.chlorine[k] + rf.held_response(k, b, float(c[b])) - h.chlorine[k])
            inflow, rf.estimator.inflow = rf.estimator.inflow, None     # without the chain
            flat.append(a.chlorine[k] + rf.held_response(k, b, float(c[b])) - h.chlorine[k])
            rf.estimator.inflow = inflow
            diff.append(a.chlorine[k] - h.chlorine[k])
    assert rf.passed[:K, m.boosters.index(down)].mean() > 0.5    # it passed its inflow
    rms = lambda x: float(np.sqrt(np.nanmean(np.asarray(x) ** 2)))  # noqa: E731
    assert rms(diff) > 0.02
    assert rms(est) < 0.4 * rms(diff) < rms(flat)


def test_a_trade_of_nodes_the_constant_holds_for_one_it_cannot_is_weighed_node_for_node():
    """Booster A controls three nodes; the constant holds 0 and 1 and never node 2. An MPC that
    doses less to pull node 2 down and loses 0 and 1 falls back, whether node 2 comes into the
    band (two lost for one gained) or not; one node lost for node 2 gained is a fair trade; a
    node the constant holds pushed the other way is no evidence."""
    st = Governor(window=3600, window_after_fault=3600, share=0.75, hold=1800, max_hold=7200)
    held = np.ones((200, 3), bool)
    held[:, 2] = False

    def run(ys):
        g = Governed(Fixed([0.2]), constant=np.array([0.3]), nodes_of=[[0, 1, 2]],
                     low=np.full(3, 0.2), high=np.full(3, 0.4), settings=st, dt=DT,
                     boosters=["A"], const_held=held)
        return g, _run(g, ys)

    g, u = run([[0.15, 0.15, 0.45]] * 20)          # lost two, node 2 still above
    assert np.all(u[:11, 0] == 0.2) and u[11, 0] == 0.3 and g.fallbacks[0]["side"] == "below"
    g, u = run([[0.15, 0.15, 0.3]] * 20)           # lost two, gained one
    assert u[11, 0] == 0.3
    g, u = run([[0.15, 0.3, 0.3]] * 20)            # lost one, gained one
    assert not g.fallbacks and np.all(u[:, 0] == 0.2)
    g, u = run([[0.45, 0.15, 0.45]] * 20)          # node 0 above while the MPC doses less
    assert not g.fallbacks


def test_on_epanet_an_mpc_trading_held_nodes_for_an_unheld_one_is_handed_back():
    """Thesis benchmark, one node's band set just above what the best constant gives there
    (the constant leaves it below the band, as a generated scenario's "not held" node): an MPC
    that doses that node's booster 0.2 mg/L over its constant to lift it pushes the booster's
    other nodes, which the constant held, above the band. The governor hands the booster back
    to its constant and those nodes come back in band; before, a booster whose nodes the
    constant held only in part was never judged."""
    from pathlib import Path

    from dwqc_cli import api, pipeline
    from dwqc_cli.partition import partition
    from dwqc_cli.plant.responses import run_schedule
    root = Path(__file__).resolve().parent.parent
    loaded, net = pipeline.load_checked(root / "scenarios" / "normal_centralized.yaml")
    mon = loaded.scenario.monitored_ids
    controls = partition(loaded.scenario, net).states[0].controls
    own = {b: [n for n in ns if all(n not in controls[o] for o in controls if o != b)]
           for b, ns in controls.items()}
    b_id = max(own, key=lambda b: len(own[b]))        # the booster with most nodes of its own
    nodes = [mon.index(n) for n in own[b_id]]
    assert len(nodes) >= 3
    c = np.array([b.initial for b in loaded.scenario.boosters], float)
    yc = run_schedule(loaded.scenario, net, c[None, :]).chlorine
    far = nodes[-1]                   # its band just above the constant's level there
    low_far = float(yc[:, far].max()) + 0.02
    loaded, net = pipeline.load_checked(loaded, {f"monitored.{far}.band":
                                                 [low_far, low_far + 0.1]})
    sc = loaded.scenario
    b = sc.booster_ids.index(b_id)
    u = c.copy()
    u[b] += 0.2
    g = Governed.of(Fixed(u), sc, net, controls, yc)
    assert [mon[j] for j in np.flatnonzero(g.unheld)] == [mon[far]]   # over the window
    gov = api.run(loaded, controller=g, baseline=False).kpis
    raw = api.run(loaded, controller=Fixed(u), baseline=False).kpis
    falls = gov["governor"]["fallbacks"]
    assert falls and {f["booster"] for f in falls} == {b_id} and falls[0]["side"] == "above"
    held = [mon[n] for n in nodes if n != far]
    share = lambda k: np.mean([k["in_band_fraction"][n] for n in held])  # noqa: E731
    assert share(raw) < 0.2 and share(gov) > share(raw) + 0.3      # 0.00 and 0.84
