"""Which candidate monitored nodes the chosen boosters can hold: gains, shares and arrivals per
(booster, node) on one map, and the reason for each node that is not held (the generator's
step 5, :mod:`dwqc_cli.scenario_gen`)."""

from __future__ import annotations

import numpy as np

from dwqc_cli.config import Scenario
from dwqc_cli.partition import Thresholds
from dwqc_cli.plant import Network

# a monitored node counts as held by a booster when its mean gain from it over the evaluation
# window is at least HOLD_MIN_GAIN, it gets that booster's water >= half of the window, the water
# arrives within HOLD_MAX_DELAY_S, and its gain is at least (low + 0.02) / (high - 0.02) of the
# booster's strongest pool node's (one booster setting must put both in band)
HOLD_MIN_GAIN = 0.1
HOLD_MAX_DELAY_S = 12 * 3600.0


def _pair_stats(sc: Scenario, net: Network, boosters: list[str], nodes: list[str]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(mean gain, share of window steps >= the partition's min_impact, earliest and latest
    arrival s) per (booster, node), each (B, N), over the scenario's evaluation window in the
    normal state (delays inf where the booster's water never arrives). Gains and arrivals are
    one map, each booster acting alone (FLOWPACED: none resets another's water), so that no
    node is called unreached that a booster's water reaches, whatever the types: SETPOINT
    boosters masking one another only shrink what each reaches, so a node this map leaves
    unreached, ``dwqc partition`` of the written scenario leaves uncontrolled too."""
    from dwqc_cli.hydraulics import operational_states
    from dwqc_cli.partition import partition

    mean, share, _ = _pair_stats_gain_only(sc, net, boosters, nodes)
    st = operational_states(sc, net)[0]
    delay = np.full(mean.shape, np.inf)
    data = sc.model_dump()
    data["boosters"] = [{"node": b, "type": "FLOWPACED"} for b in boosters]
    data["monitored"] = [{"node": n} for n in nodes]
    part = partition(Scenario.model_validate(data), net, states=[st]).states[0]
    latest = delay.copy()
    for i, b in enumerate(boosters):
        for j, n in enumerate(nodes):
            d = part.delay_min.get(b, {}).get(n)
            if d is not None and np.isfinite(d[0]):
                delay[i, j] = d[0] * 60.0
                latest[i, j] = d[1] * 60.0 if np.isfinite(d[1]) else d[0] * 60.0
    return mean, share, delay, latest


def _pair_stats_gain_only(sc: Scenario, net: Network, boosters: list[str], nodes: list[str]):
    """(mean gain, share of window steps >= min_impact, None) per (booster, node), (B, N),
    each booster acting alone."""
    from dwqc_cli.config.checks import evaluation_window, resolved_duration
    from dwqc_cli.hydraulics import operational_states
    from dwqc_cli.partition import step_gains

    st = operational_states(sc, net)[0]
    dt = float(sc.time.control_step)
    g = step_gains(net, st, boosters, nodes, control_step_s=dt, tau_s=dt / 2)
    w0, w1 = evaluation_window(sc, resolved_duration(sc, net))
    gw = g[:, :, max(int(round(w0 / dt)) - 1, 0):int(round(w1 / dt))]
    return gw.mean(axis=2), (gw >= Thresholds().min_impact).mean(axis=2), None


def _basic_hold(mean: np.ndarray, share: np.ndarray, delay: np.ndarray,
                boosters: list[str] | None = None
                ) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(candidate (N,) bool, best booster (N,), reason per node): the best booster's mean gain
    >= HOLD_MIN_GAIN, its water there >= half of the window, arriving within HOLD_MAX_DELAY_S.
    A reason says whether the booster's water reaches the node (the partition's share test,
    the same map): a weak booster is "reaches it, too weakly", never "no arrival"."""

    min_share = Thresholds().min_share
    best = np.argmax(mean, axis=0)
    ok = np.zeros(mean.shape[1], bool)
    why = []
    for j in range(mean.shape[1]):
        b = int(best[j])
        name = boosters[b] if boosters else str(b)
        g, sh, d = float(mean[b, j]), float(share[b, j]), float(delay[b, j])
        if g < HOLD_MIN_GAIN:
            why.append(f"booster {name}'s water reaches it ({sh:.0%} of the window) but too "
                       f"weakly to hold the band: at most {g:.0%} of its added chlorine "
                       f"arrives (needs {HOLD_MIN_GAIN:.0%})"
                       if sh >= min_share else
                       f"no booster's water reaches it for half of the window (at most "
                       f"{g:.0%} of booster {name}'s added chlorine arrives)")
        elif sh < min_share:
            why.append(f"booster {name}'s water there only {sh:.0%} of the window")
        elif not np.isfinite(d):
            why.append(f"booster {name}: the partition records no arrival time in the window")
        elif d > HOLD_MAX_DELAY_S:
            why.append(f"booster {name}'s water takes {d / 3600:.1f} h to arrive (more "
                       f"than {HOLD_MAX_DELAY_S / 3600:g} h)")
        else:
            ok[j] = True
            why.append(f"held by {name}: {g:.0%} of its added chlorine arrives, after "
                       f"{d / 3600:.1f} h")
    return ok, best, why
