"""One run record as pandas frames, for notebooks (:class:`RunFrames`).

Every frame is indexed by the time since the start of the run, a ``pandas.TimedeltaIndex``
named ``time`` (so ``frame.plot()`` draws against a time axis; ``frame.index.total_seconds()``
gives seconds), with one column per element, named by the .inp's own text ids (``"9"``, not 9).
The same class serves the controlled run, its uncontrolled baseline and the constant-dosing
yardstick, so the three compare column by column.

The ``plot_*`` helpers draw with matplotlib (imported on first use) on the same time axis as
pandas' own ``.plot()``; each takes an optional ``ax`` and returns the axes it drew on.
"""

from __future__ import annotations

from typing import Any, Iterable

import numpy as np
import pandas as pd

from dwqc_cli.config.bands import band_arrays
from dwqc_cli.results.kpis import compute_kpis

TIME = "time"       # the index's name


def time_index(times_s: Iterable[float]) -> pd.TimedeltaIndex:
    """A ``TimedeltaIndex`` named ``time`` from times in seconds since the start of the run."""
    return pd.TimedeltaIndex(pd.to_timedelta(np.asarray(times_s, dtype=float), unit="s"),
                             name=TIME)


def wide(times_s: Iterable[float], values: Any, ids: Iterable[str], element: str = "node"
         ) -> pd.DataFrame:
    """A wide frame: index :func:`time_index`, one float column per id (as ``str``), the
    columns' name ``element``."""
    df = pd.DataFrame(np.asarray(values, dtype=float), columns=[str(i) for i in ids],
                      index=time_index(times_s))
    df.columns.name = element
    return df


class RunFrames:
    """pandas views of one run record (:class:`~dwqc_cli.simulate.RunRecord`).

    Parameters
    ----------
    record
        The run's record: times in s, chlorine in mg/L, the network's flow and pressure units.
    label
        What the run is, for legends: ``"controlled"``, ``"uncontrolled"``, ``"constant dosing"``.

    Attributes
    ----------
    record
        The record itself (numpy arrays), for what the frames do not cover.
    """

    def __init__(self, record: Any, label: str = "run") -> None:
        self.record = record
        self.label = label
        self._kpis: dict | None = None

    def __repr__(self) -> str:
        r = self.record
        return (f"<RunFrames {self.label}: {len(r.times)} steps of "
                f"{float(r.scenario.time.control_step):g} s, {len(r.quality_nodes)} nodes>")

    # ------------------------------------------------------------------ frames
    @property
    def node(self) -> dict[str, pd.DataFrame]:
        """Wide node frames (index ``time``, columns node ids): ``chlorine_mg_L`` (true chlorine
        at the recorded nodes: monitored nodes then boosters, or every node), mg/L;
        ``chlorine_measured_mg_L`` (monitored nodes, as the controller read them, sensor
        faults included), mg/L; ``injection_mg_L`` (boosters' set values; mg/min for MASS
        boosters); ``pressure`` (every node, the network's pressure unit, ``units``)."""
        r, sc = self.record, self.record.scenario
        return {"chlorine_mg_L": wide(r.times, r.node_quality, r.quality_nodes),
                "chlorine_measured_mg_L": wide(r.times, r.chlorine_measured, sc.monitored_ids),
                "injection_mg_L": wide(r.times, r.injection, sc.booster_ids),
                "pressure": wide(r.times, r.pressure, r.network.node_ids)}

    @property
    def link(self) -> dict[str, pd.DataFrame]:
        """Wide link frames (index ``time``, columns link ids): ``flow`` in the network's flow
        unit (``units['flow']``), positive in the link's direction."""
        r = self.record
        return {"flow": wide(r.times, r.flow, r.network.link_ids, "link")}

    @property
    def monitored(self) -> pd.DataFrame:
        """True chlorine at the monitored nodes, mg/L (index ``time``, columns their ids in the
        scenario's order): what the KPIs score."""
        r = self.record
        return wide(r.times, r.chlorine, r.scenario.monitored_ids)

    @property
    def boosters(self) -> pd.DataFrame:
        """The boosters' set values, mg/L (mg/min for MASS boosters), each held over the step
        that starts at its time (index ``time``, columns booster ids)."""
        r = self.record
        return wide(r.times, r.injection, r.scenario.booster_ids)

    @property
    def roles(self) -> pd.Series:
        """The role of each column of ``node['chlorine_mg_L']``: ``monitored``, ``booster``,
        ``monitored booster`` or ``recorded`` (index: node ids)."""
        sc = self.record.scenario
        mon, boo = set(sc.monitored_ids), set(sc.booster_ids)
        ids = [str(n) for n in self.record.quality_nodes]
        role = [" ".join(w for w, s in (("monitored", mon), ("booster", boo)) if n in s)
                or "recorded" for n in ids]
        return pd.Series(role, index=pd.Index(ids, name="node"), name="role")

    @property
    def band(self) -> pd.DataFrame:
        """Each monitored node's band, mg/L (index: node ids): ``low``, ``high``,
        ``safety_zone`` (the controller's margin) and the tightened band ``tight_low`` /
        ``tight_high`` (low + safety zone, high - safety zone)."""
        r = self.record
        sc = r.scenario
        mon = sc.monitored_ids
        lo, hi = band_arrays(sc, mon)
        sz = np.array([float((r.safety_zone or {}).get(n, 0.0)) for n in mon])
        return pd.DataFrame({"low": lo, "high": hi, "safety_zone": sz, "tight_low": lo + sz,
                             "tight_high": hi - sz}, index=pd.Index(mon, name="node"))

    @property
    def faults(self) -> pd.DataFrame:
        """The scenario's faults (index: fault ids): ``type``, ``start`` and ``end`` as
        Timedeltas from the start of the run (``end`` NaT: not repaired)."""
        rows = [{"id": f.id, "type": f.type, "start": pd.Timedelta(seconds=float(f.start)),
                 "end": pd.Timedelta(seconds=float(f.end)) if f.end is not None else pd.NaT}
                for f in self.record.scenario.faults]
        return pd.DataFrame(rows, columns=["id", "type", "start", "end"]).set_index("id")

    @property
    def units(self) -> dict[str, str]:
        """The unit of each frame (and of the index)."""
        net = self.record.network
        return {"chlorine_mg_L": "mg/L", "chlorine_measured_mg_L": "mg/L",
                "injection_mg_L": "mg/L (MASS boosters: mg/min)", "monitored": "mg/L",
                "boosters": "mg/L (MASS boosters: mg/min)", "pressure": net.pressure_units,
                "flow": net.flow_units, TIME: "time since the start of the run"}

    @property
    def kpis(self) -> dict:
        """This record's KPIs as kpis.json computes them (for a baseline: what it scored)."""
        if self._kpis is None:
            self._kpis = compute_kpis(self.record)
        return self._kpis

    # ------------------------------------------------------------------ plots
    def plot_chlorine(self, nodes: Iterable[str] | None = None, ax=None, *,
                      others: Iterable["RunFrames"] = (), band: bool = True,
                      faults: bool = True):
        """Chlorine at monitored nodes against time, mg/L, with the band (shaded; the
        tightened band dashed) and the fault windows (red spans).

        Parameters
        ----------
        nodes
            Node ids (default: every monitored node); any recorded node may be named.
        ax
            Matplotlib axes to draw on (default: a new figure).
        others
            Other runs of the same plant (the baseline, constant dosing) drawn thinner, grey.
        band, faults
            Whether to draw the band (of the first monitored node named) and the fault windows.

        Returns
        -------
        matplotlib.axes.Axes
        """
        ax = _axes(ax)
        frame = self.node["chlorine_mg_L"]
        cols = [str(n) for n in (nodes if nodes is not None else self.record.scenario.monitored_ids)]
        missing = [c for c in cols if c not in frame.columns]
        if missing:
            raise KeyError(f"nodes {missing} were not recorded (recorded: {list(frame.columns)})")
        styles = ("--", ":", "-.")
        for k, other in enumerate(others):
            of = other.node["chlorine_mg_L"]
            for c in cols:
                if c in of.columns:
                    of[c].plot(ax=ax, color="grey", lw=0.9, ls=styles[k % 3],
                               label=f"{c} ({other.label})")
        for c in cols:
            frame[c].plot(ax=ax, lw=1.4, label=f"{c} ({self.label})" if others else c)
        b = self.band
        shown = [c for c in cols if c in b.index]
        if band and shown:
            row = b.loc[shown[0]]
            ax.axhspan(row["low"], row["high"], color="tab:green", alpha=0.12, label="band")
            if row["safety_zone"] > 0:
                for y in (row["tight_low"], row["tight_high"]):
                    ax.axhline(y, color="tab:green", lw=0.8, ls="--")
        if faults:
            self._fault_spans(ax)
        ax.set_ylabel("chlorine (mg/L)")
        _time_axis(ax, self.record.times)
        ax.legend(fontsize=8, ncol=2)
        return ax

    def plot_boosters(self, boosters: Iterable[str] | None = None, ax=None):
        """The boosters' set values against time (steps held over each control step), in
        mg/L (mg/min for MASS boosters), with the fault windows.

        Parameters
        ----------
        boosters
            Booster node ids (default: every booster).
        ax
            Matplotlib axes to draw on (default: a new figure).

        Returns
        -------
        matplotlib.axes.Axes
        """
        ax = _axes(ax)
        frame = self.boosters
        cols = [str(b) for b in (boosters if boosters is not None else frame.columns)]
        frame[cols].plot(ax=ax, drawstyle="steps-post", lw=1.2)
        self._fault_spans(ax)
        ax.set_ylabel("booster set value (mg/L)")
        _time_axis(ax, self.record.times)
        ax.legend(fontsize=8, ncol=2, title="booster")
        return ax

    def _fault_spans(self, ax) -> None:
        end_s = float(self.record.times[-1]) if len(self.record.times) else 0.0
        for k, f in enumerate(self.record.scenario.faults):
            stop = float(f.end) if f.end is not None else end_s
            ax.axvspan(_x(float(f.start)), _x(stop), color="tab:red", alpha=0.12,
                       label="fault" if k == 0 else None)


def _axes(ax):
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt
    return plt.subplots(figsize=(9, 3.5), layout="constrained")[1]


def _x(seconds: float) -> float:
    """A time in s as the x value pandas plots a :func:`time_index` at (its integer ticks in
    the index's own resolution)."""
    return float(time_index([seconds]).asi8[0])


def _time_axis(ax, times_s) -> None:
    """Ticks at whole hours (at most about 12), labelled h:mm by pandas' formatter."""
    from matplotlib.ticker import MultipleLocator
    span_h = (float(times_s[-1]) - float(times_s[0])) / 3600.0 if len(times_s) else 0.0
    if span_h >= 1:
        step_h = next(s for s in (1, 2, 3, 4, 6, 12, 24, 48) if span_h / s <= 12 or s == 48)
        ax.xaxis.set_major_locator(MultipleLocator(_x(step_h * 3600.0)))
    ax.set_xlabel("time since start (h:mm:ss)")
