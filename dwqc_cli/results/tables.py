"""Tidy tables: one row per (time, element, variable), and the uncontrolled baseline's table.

``timeseries.parquet`` columns: ``time_s`` (s), ``element`` (the .inp id), ``element_type``
(``node`` or ``link``), ``role`` (``monitored``, ``booster`` or ``other``), ``variable`` and
``value``. Node and link ids may coincide in an .inp (node 10 and pipe 10): filter on
``element_type`` first. Variable names do not depend on the network: units are in the file's
``dwqc`` metadata (:func:`timeseries_metadata`), together with each monitored node's band.
"""

from __future__ import annotations

import io
import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

ROLES = ("monitored", "booster", "other")
ELEMENT_TYPES = ("node", "link")

# units of the variables whose unit does not depend on the network (flow, pressure: metadata)
UNITS = {"time_s": "s", "chlorine_mg_L": "mg/L", "chlorine_measured_mg_L": "mg/L",
         "injection_mg_L": "mg/L (MASS boosters: mg/min)"}


def _block(times: np.ndarray, values: np.ndarray, elements, variable: str, kind: str,
           roles: dict[str, str]) -> dict:
    """One variable's rows: ``time_s`` and ``value`` as arrays, the categorical columns as one
    value per element (tiled over the times by :func:`_categorical`)."""
    values = np.asarray(values, dtype=float)
    n_t, n_e = values.shape
    elements = [str(e) for e in elements]
    return {"n_t": n_t, "time_s": np.repeat(times.astype(float), n_e),
            "value": values.reshape(-1), "element": elements, "element_type": [kind] * n_e,
            "role": [roles.get(e, "other") if kind == "node" else "other" for e in elements],
            "variable": [variable] * n_e}


def _categorical(blocks: list[dict], key: str, categories) -> pd.Categorical:
    """Column ``key`` of all ``blocks`` as a categorical built from integer codes (an object
    array of ids, then hashed into categories, took gigabytes and most of the write time of
    a 1 s step over a day: millions of rows)."""
    index = {c: k for k, c in enumerate(categories)}
    codes = [np.tile(np.array([index[x] for x in b[key]], dtype=np.int32), b["n_t"])
             for b in blocks]
    return pd.Categorical.from_codes(np.concatenate(codes), categories=list(categories))


def node_roles(scenario) -> dict[str, str]:
    """Node id -> ``booster`` or ``monitored`` (a booster that is also monitored: booster)."""
    roles = {n: "monitored" for n in scenario.monitored_ids}
    roles.update({b: "booster" for b in scenario.booster_ids})
    return roles


def timeseries_frame(record) -> pd.DataFrame:
    """The run's time series as a tidy frame (see the module docstring). Variables:
    ``chlorine_mg_L`` (recorded nodes: monitored nodes and boosters, or all nodes),
    ``chlorine_measured_mg_L`` (monitored nodes, as the controller saw them),
    ``injection_mg_L`` (boosters, the value applied over the step starting at ``time_s``; mg/min
    for MASS boosters), ``flow`` (links, the network's flow units, + in the link's direction)
    and ``pressure`` (nodes, psi or m)."""
    sc, net, t = record.scenario, record.network, record.times
    roles = node_roles(sc)
    blocks = [
        _block(t, record.node_quality, record.quality_nodes, "chlorine_mg_L", "node", roles),
        _block(t, record.chlorine_measured, sc.monitored_ids, "chlorine_measured_mg_L", "node",
               roles),
        _block(t, record.injection, sc.booster_ids, "injection_mg_L", "node", roles),
        _block(t, record.flow, net.link_ids, "flow", "link", roles),
        _block(t, record.pressure, net.node_ids, "pressure", "node", roles),
    ]
    # categories as astype("category") makes them: sorted ids and variables
    elements = sorted({e for b in blocks for e in b["element"]})
    variables = sorted({b["variable"][0] for b in blocks if b["variable"]})
    return pd.DataFrame({
        "time_s": np.concatenate([b["time_s"] for b in blocks]),
        "element": _categorical(blocks, "element", elements),
        "element_type": _categorical(blocks, "element_type", ELEMENT_TYPES),
        "role": _categorical(blocks, "role", ROLES),
        "variable": _categorical(blocks, "variable", variables),
        "value": np.concatenate([b["value"] for b in blocks]),
    })


def timeseries_metadata(record, **extra) -> dict:
    """The ``dwqc`` metadata of timeseries.parquet: units of every variable, each monitored
    node's band (mg/L), the safety zone per node (mg/L), MASS boosters, plus ``extra``."""
    sc, net = record.scenario, record.network
    return {
        "scenario": sc.name,
        "units": {**UNITS, "flow": net.flow_units, "pressure": net.pressure_units},
        "flow_units": net.flow_units,
        "pressure_units": net.pressure_units,
        "band_mg_L": {n: [sc.band_of(n).low, sc.band_of(n).high] for n in sc.monitored_ids},
        "safety_zone_mg_L": {n: float(v) for n, v in record.safety_zone.items()},
        "mass_boosters": [b.node for b in sc.boosters if b.type == "MASS"],
        **extra,
    }


def parquet_bytes(df: pd.DataFrame, metadata: dict | None = None) -> bytes:
    """Parquet (zstd) with ``dwqc`` metadata (units, scenario) in the file's key-value metadata."""
    table = pa.Table.from_pandas(df, preserve_index=False)
    meta = dict(table.schema.metadata or {})
    meta[b"dwqc"] = json.dumps(metadata or {}).encode()
    table = table.replace_schema_metadata(meta)
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    return buf.getvalue()


def read_parquet_metadata(path) -> dict:
    meta = pq.read_schema(path).metadata or {}
    return json.loads(meta.get(b"dwqc", b"{}"))


# --------------------------------------------------------------------------- baseline

BASELINE = "baseline.parquet"


def baseline_frame(record) -> pd.DataFrame:
    """The uncontrolled run's chlorine at the monitored nodes, wide: column ``time_s`` (s) and
    one column per monitored node id (mg/L, the plant's true values)."""
    sc = record.scenario
    data = {"time_s": np.asarray(record.times, dtype=float)}
    for k, n in enumerate(sc.monitored_ids):
        data[n] = np.asarray(record.chlorine[:, k], dtype=float)
    return pd.DataFrame(data)


def baseline_bytes(record, kpis: dict) -> bytes:
    """``baseline.parquet``: :func:`baseline_frame` with the uncontrolled run's in-band shares
    (0..1 over the evaluation window, from ``kpis`` = its compute_kpis) in the metadata."""
    meta = {"what": "uncontrolled baseline: the .inp's own sources, same plant and faults",
            "units": {"time_s": "s", "chlorine": "mg/L"},
            "in_band_fraction": kpis.get("in_band_fraction"),
            "in_band_fraction_overall": kpis.get("in_band_fraction_overall"),
            "tightened_band_fraction_overall": kpis.get("tightened_band_fraction_overall"),
            "evaluation_window_h": kpis.get("evaluation_window_h"),
            "chlorine_mg_L": kpis.get("chlorine_mg_L")}
    return parquet_bytes(baseline_frame(record), meta)
