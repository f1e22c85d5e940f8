"""Tidy tables: one row per (time, element, variable), units in the variable name."""

from __future__ import annotations

import io
import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq


def _block(times: np.ndarray, values: np.ndarray, elements, variable: str,
           kind: str) -> dict[str, np.ndarray]:
    values = np.asarray(values, dtype=float)
    n_t, n_e = values.shape
    return {
        "time_s": np.repeat(times.astype(float), n_e),
        "element": np.tile(np.asarray(elements, dtype=object), n_t),
        "element_type": np.full(n_t * n_e, kind, dtype=object),
        "variable": np.full(n_t * n_e, variable, dtype=object),
        "value": values.reshape(-1),
    }


def timeseries_frame(record) -> pd.DataFrame:
    """The run's time series as a tidy frame (columns time_s, element, element_type, variable,
    value). Variables: chlorine_mg_L, chlorine_measured_mg_L, band_low_mg_L, band_high_mg_L
    (monitored nodes), injection_mg_L (boosters; mg/min for MASS boosters), flow_<units>
    (links), pressure_<psi|m> (nodes)."""
    sc, net, t = record.scenario, record.network, record.times
    mon = sc.monitored_ids
    lows = np.array([sc.band_of(n).low for n in mon])
    highs = np.array([sc.band_of(n).high for n in mon])
    ones = np.ones((len(t), 1))
    blocks = [
        _block(t, record.node_quality, record.quality_nodes, "chlorine_mg_L", "node"),
        _block(t, record.chlorine_measured, mon, "chlorine_measured_mg_L", "node"),
        _block(t, ones * lows, mon, "band_low_mg_L", "node"),
        _block(t, ones * highs, mon, "band_high_mg_L", "node"),
        _block(t, record.injection, sc.booster_ids, "injection_mg_L", "booster"),
        _block(t, record.flow, net.link_ids, f"flow_{net.flow_units}", "link"),
        _block(t, record.pressure, net.node_ids, f"pressure_{net.pressure_units}", "node"),
    ]
    cols = {k: np.concatenate([b[k] for b in blocks]) for k in blocks[0]}
    df = pd.DataFrame(cols)
    for c in ("element", "element_type", "variable"):
        df[c] = df[c].astype("category")
    return df


UNITS = {"time_s": "s", "chlorine_mg_L": "mg/L", "chlorine_measured_mg_L": "mg/L",
         "band_low_mg_L": "mg/L", "band_high_mg_L": "mg/L", "injection_mg_L": "mg/L (MASS: mg/min)"}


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
