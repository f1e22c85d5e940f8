"""`partition`: every operational state of a scenario -> controllability, zones, regions, critical
pipes, zone states; plus node-to-node models, booster selection and pipe transit times."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dwqc_cli.config.checks import check_scenario, evaluation_window, resolved_duration
from dwqc_cli.config.loader import LoadedScenario
from dwqc_cli.config.models import Scenario
from dwqc_cli.errors import ScenarioError
from dwqc_cli.hydraulics import OperationalState, operational_states
from dwqc_cli.partition.gains import step_gains
from dwqc_cli.partition.kernel import path_kernel
from dwqc_cli.partition.reach import reach
from dwqc_cli.partition.transport import link_transport
from dwqc_cli.partition.zones import (PartitionResult, StatePartition, Thresholds,  # noqa: F401
                                      controllability, critical_links, faulted_links,
                                      zone_states, zones_and_regions)
from dwqc_cli.plant import Network, read_network


def _scenario(loaded: LoadedScenario | Scenario) -> Scenario:
    return loaded.scenario if isinstance(loaded, LoadedScenario) else loaded


def partition(loaded: LoadedScenario | Scenario, network: Network | None = None, *,
              thresholds: Thresholds = Thresholds(), tau_s: float | None = None,
              states: list[OperationalState] | None = None, keep_kernels: bool = False,
              boosters: list[str] | None = None, prune: float = 1e-4,
              method: str = "auto") -> PartitionResult:
    """Partition every operational state of a scenario (thesis 3.4.1.1, 3.6).

    ``tau_s`` tracking step, default control_step/2 (thesis eq. 3.30). ``boosters`` overrides
    the scenario's (e.g. proposed ones, as SETPOINT). ``method``: ``"reach"`` per-booster
    gains + arrival tracking (:mod:`.reach`; scales to 10,000-node grids), ``"kernel"`` the full
    path kernel (``prune``: its coefficients below it are dropped as they arise), ``"auto"``
    (default) the kernel when ``keep_kernels`` else reach. Both give the same controllability on
    the benchmark (tests/test_partition_routes.py). Long because it is the stage's sequence per
    state (hydraulics, route, controllability, zones, critical pipes), read top to bottom."""
    if method not in ("auto", "kernel", "reach"):
        raise ScenarioError(f"partition method '{method}': use auto, kernel or reach")
    use_kernel = method == "kernel" or (method == "auto" and keep_kernels)
    sc = _scenario(loaded)
    net = network or read_network(sc.network)
    problems = [p for p in check_scenario(sc, net, str(getattr(loaded, "path", sc.name)))
                if "boosters" in p or "monitored" in p or "faults" in p]
    if problems:
        raise ScenarioError(problems[0], problems=problems)
    if not sc.monitored:
        raise ScenarioError("the scenario lists no monitored nodes", field="monitored",
                            fix="add monitored: [node ids]")
    bspec = list(sc.boosters) if boosters is None else list(boosters)
    if not bspec:
        raise ScenarioError("the scenario lists no boosters", field="boosters",
                            fix="add boosters, or use --select-boosters K to propose some")
    bids = [b if isinstance(b, str) else b.node for b in bspec]
    for b in bids:
        if not net.has_node(b):
            raise ScenarioError(f"booster '{b}' is not a node of {net.path.name}",
                                field="boosters", fix="use a junction or tank id from the .inp")
    mon = sc.monitored_ids
    dt = float(sc.time.control_step)
    dur = resolved_duration(sc, net)
    w0, w1 = evaluation_window(sc, dur)
    window = (int(round(w0 / dt)), int(round(w1 / dt)) + 1)
    states = states if states is not None else operational_states(sc, net)
    tau = tau_s if tau_s is not None else dt / 2
    out: list[StatePartition] = []
    normal_controls: dict[str, list[str]] | None = None
    base_critical: list[dict] = []
    for st in states:
        if not st.ok:
            out.append(StatePartition(name=st.name, active_faults=st.active_faults, controls={},
                                      delay_min={}, impact={}, share={}, zones=[], regions=[],
                                      uncontrolled=list(mon), critical_pipes=[],
                                      zone_state={}, error=st.error,
                                      warnings=[f"no hydraulics: {st.error}"]))
            continue
        active = [b for b in bspec if (b if isinstance(b, str) else b.node)
                  not in st.booster_failures]
        if use_kernel:
            k = path_kernel(net, st, active, mon, dt, tau_s=tau, prune=prune)
            k.meta["min_coef"] = thresholds.delay_min_coef
        else:
            k = reach(net, st, active, mon, dt, tau_s=tau, min_coef=thresholds.delay_min_coef)
        controls, delays, impacts, shares = controllability(k, window, thresholds)
        for b in bids:
            controls.setdefault(b, [])
        zones, regions = zones_and_regions(controls)
        covered = {n for v in controls.values() for n in v}
        unc = [n for n in mon if n not in covered]
        warns = list(st.warnings)
        disc = [n for n in mon if n in st.disconnected]
        if disc:
            warns.append(f"monitored node(s) {', '.join(disc)} cut off from every source in "
                         f"state '{st.name}': listed as uncontrolled")
        if normal_controls is None:
            normal_controls = {b: list(v) for b, v in controls.items()}
            base_critical = critical_links(net, bids, normal_controls)
        lost = faulted_links(st)
        if st.is_normal:
            crit = [dict(c, faulted=False) for c in base_critical]
            zstate = {b: "normal" for b, v in normal_controls.items() if v}
        else:
            crit = [dict(c, faulted=True) for c in base_critical if c["link"] in lost]
            have = {c["link"] for c in crit}
            crit += [dict(c, faulted=False) for c in critical_links(net, bids, normal_controls, lost)
                     if c["link"] not in have]
            zstate = zone_states(normal_controls, controls)
        out.append(StatePartition(name=st.name, active_faults=st.active_faults, controls=controls,
                                  delay_min=delays, impact=impacts, share=shares, zones=zones,
                                  regions=regions, uncontrolled=unc, critical_pipes=crit,
                                  zone_state=zstate, disconnected=list(st.disconnected),
                                  warnings=warns, kernel=k if keep_kernels else None,
                                  method="kernel" if use_kernel else "reach"))
    return PartitionResult(scenario=sc.name or "scenario", network=net, boosters=tuple(bids),
                           monitored=tuple(mon), states=out, window_s=(w0, w1),
                           thresholds=thresholds)


def select_boosters(loaded: LoadedScenario | Scenario, k: int, network: Network | None = None, *,
                    candidates: list[str] | None = None, thresholds: Thresholds = Thresholds(),
                    tau_s: float | None = None) -> list[str]:
    """Greedy K booster locations maximising coverage of the monitored nodes in the normal
    state: each candidate (default every junction) acts alone (superposition, thesis 3.4.1.1);
    a node counts as covered under the same thresholds as :func:`partition`. Ties go to the
    larger total gain."""
    sc = _scenario(loaded)
    net = network or read_network(sc.network)
    if k < 1:
        raise ScenarioError(f"--select-boosters {k}: need K >= 1", fix="give a positive K")
    st = operational_states(sc, net)[0]
    if not st.ok:
        raise ScenarioError(f"normal state has no hydraulics: {st.error}")
    cands = candidates or [n for n, t in zip(net.node_ids, net.node_types) if t == "junction"]
    mon = sc.monitored_ids
    dt = float(sc.time.control_step)
    g = step_gains(net, st, cands, mon, control_step_s=dt, tau_s=tau_s or dt / 2)
    dur = resolved_duration(sc, net)
    w0, w1 = evaluation_window(sc, dur)
    m0, m1 = int(round(w0 / dt)) - 1, int(round(w1 / dt))
    gw = g[:, :, max(m0, 0):m1]
    cover = (gw >= thresholds.min_impact).mean(axis=2) >= thresholds.min_share   # (C, N)
    total = gw.mean(axis=2).sum(axis=1)
    chosen: list[int] = []
    covered = np.zeros(len(mon), dtype=bool)
    for _ in range(min(k, len(cands))):
        gain = (cover & ~covered[None, :]).sum(axis=1).astype(float)
        gain[chosen] = -1
        score = gain + 1e-6 * total / max(total.max(), 1e-12)
        best = int(np.argmax(score))
        if gain[best] < 0:
            break
        chosen.append(best)
        covered |= cover[best]
    return [cands[i] for i in chosen]


def pipe_transit(network: Network, state: OperationalState, link: str, *,
                 tau_s: float = 60.0, horizon_s: float | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(times s, transit time s) of water leaving ``link`` at each tracking time (NaN where no
    flow or the water was in the link at t = 0)."""
    if not network.has_link(link):
        raise ScenarioError(f"link '{link}' is not a link of {network.path.name}")
    h = horizon_s or float(state.record.times[-1] + state.record.durations[-1])
    tr = link_transport(network, state, tau_s, h)
    j = network.link_index(link)
    return tr.times, tr.times - tr.entry_s[:, j]


@dataclass(frozen=True, eq=False)
class NodeToNode:
    """Node-to-node models (thesis 3.4.1.2): for each link carrying water from node ``src`` to its
    nearest downstream node ``dst`` at control time t_m, y_dst(m) gets
    ``coef * y_src(m - d)`` (d control steps, split between floor and ceil of the exact delay so
    the model chains along paths), coef = dst's inflow share of the link x decay."""

    nodes: tuple[str, ...]
    control_step_s: float
    m: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    link: np.ndarray
    d: np.ndarray
    coef: np.ndarray

    def between(self, src: str, dst: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(m, d, coef) of the model src -> dst."""
        i, j = self.nodes.index(src), self.nodes.index(dst)
        s = (self.src == i) & (self.dst == j)
        return self.m[s], self.d[s], self.coef[s]


def node_to_node(network: Network, state: OperationalState, control_step_s: float | None = None,
                 *, tau_s: float | None = None) -> NodeToNode:
    """Node-to-node models of every link of ``state`` at every control time."""
    dt = float(control_step_s or state.control_step_s)
    tau = tau_s or dt / 5
    ratio = max(1, int(round(dt / tau)))
    tau = dt / ratio
    h = float(state.record.times[-1] + state.record.durations[-1])
    n_steps = int(np.floor(h / dt + 1e-9))
    tr = link_transport(network, state, tau, n_steps * dt)
    lv = np.arange(ratio, n_steps * ratio + 1, ratio)
    ex, sr = tr.exit[lv], tr.src[lv]
    qa = np.abs(tr.flow[lv])
    sumin = np.zeros((lv.size, network.n_nodes))
    jj = np.broadcast_to(np.arange(lv.size)[:, None], ex.shape)
    ok = ex >= 0
    np.add.at(sumin, (jj[ok], ex[ok]), qa[ok])
    junction = np.array([t == "junction" for t in network.node_types])
    sumin += np.where(junction[None, :] & (tr.demand[lv] < 0), -tr.demand[lv], 0.0)
    val = ok & (sr >= 0) & (sr != ex)
    m_i, l_i = np.nonzero(val)
    e, s = ex[m_i, l_i], sr[m_i, l_i]
    coef = qa[m_i, l_i] / sumin[m_i, e] * tr.survive[lv][m_i, l_i]
    delay = (tr.times[lv][m_i] - tr.entry_s[lv][m_i, l_i]) / dt
    d0 = np.floor(delay)
    th = delay - d0
    m = np.concatenate([m_i + 1, m_i + 1])
    d = np.concatenate([d0, d0 + 1]).astype(np.int64)
    c = np.concatenate([coef * (1 - th), coef * th])
    keep = c > 1e-9
    return NodeToNode(nodes=network.node_ids, control_step_s=dt, m=m[keep],
                      src=np.concatenate([s, s])[keep], dst=np.concatenate([e, e])[keep],
                      link=np.concatenate([l_i, l_i])[keep], d=d[keep], coef=c[keep])
