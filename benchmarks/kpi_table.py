"""KPIs of every shipped scenario, before and after a change that moves trajectories.

    python benchmarks/kpi_table.py --save before.json [--scenarios normal pipe17_break]
    ... change the code ...
    python benchmarks/kpi_table.py --save after.json
    python benchmarks/kpi_table.py --compare before.json after.json

Each scenario of ``scenarios/`` (or the named ones) is run in memory (``dwqc_cli.run``, the
constant-dosing yardstick included) and its in-band share, tightened-band share and chlorine
(kg) are kept, with the constant-dosing run's in-band share beside them. ``--compare`` prints
one row per scenario and marks the rows outside the project's tolerances: in band +-0.001,
tightened band +-0.005, chlorine +-1 %. A scenario that fails to run is recorded with its
error (so a change that breaks one shows as a row, not a crash).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parent.parent
TOL = {"in_band": 1e-3, "tightened": 5e-3, "kg_rel": 1e-2}


def measure(names: list[str]) -> dict:
    """Run each scenario; returns name -> {in_band, tightened, kg, constant, wall_s} or
    {error}."""
    import dwqc_cli
    out = {}
    for name in names:
        t0 = time.perf_counter()
        try:
            r = dwqc_cli.run(ROOT / "scenarios" / f"{name}.yaml")
            k = r.kpis
            out[name] = {"in_band": k.get("in_band_fraction_overall"),
                         "tightened": k.get("tightened_band_fraction_overall"),
                         "kg": k.get("chlorine_injected_kg"),
                         "constant": (k.get("constant_dosing") or {}).get(
                             "in_band_fraction_overall"),
                         "wall_s": round(time.perf_counter() - t0, 1)}
        except Exception as exc:  # noqa: BLE001  (a row, not a crash)
            out[name] = {"error": f"{type(exc).__name__}: {exc}"[:200]}
        print(name, out[name], file=sys.stderr, flush=True)
    return out


def _off(a, b, key) -> bool:
    if a is None or b is None:
        return a is not b
    if key == "kg":
        return abs(b - a) > TOL["kg_rel"] * max(abs(a), 1e-12)
    return abs(b - a) > TOL[key]


def compare(before: dict, after: dict) -> int:
    """Print the table; returns the number of rows outside the tolerances."""
    t = Table(title="KPIs before -> after (* outside in band +-0.001, tightened +-0.005, "
                    "kg +-1 %)")
    for c in ("scenario", "in band", "tightened", "chlorine kg", "constant dosing", ""):
        t.add_column(c)
    bad = 0
    for name in sorted(set(before) | set(after)):
        a, b = before.get(name, {}), after.get(name, {})
        if "error" in a or "error" in b or not a or not b:
            t.add_row(name, "", "", "", "", f"error: {a.get('error') or b.get('error') or 'missing'}")
            bad += bool(("error" in b) or not b)
            continue
        cells, flag = [], False
        for key in ("in_band", "tightened", "kg"):
            off = _off(a[key], b[key], key)
            flag |= off
            cells.append(f"{a[key]:.4f} -> {b[key]:.4f}{' *' if off else ''}"
                         if a[key] is not None and b[key] is not None else f"{a[key]} -> {b[key]}")
        c = b.get("constant")
        t.add_row(name, *cells, "" if c is None else f"{c:.4f}", "*" if flag else "")
        bad += flag
    Console(width=200).print(t)
    return bad


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", nargs="*", help="names in scenarios/ (default all)")
    ap.add_argument("--save", type=Path, help="write the measured KPIs here (JSON)")
    ap.add_argument("--compare", nargs=2, type=Path, metavar=("BEFORE", "AFTER"))
    a = ap.parse_args()
    if a.compare:
        before, after = (json.loads(p.read_text()) for p in a.compare)
        return 1 if compare(before, after) else 0
    names = a.scenarios or sorted(p.stem for p in (ROOT / "scenarios").glob("*.yaml"))
    got = measure(names)
    if a.save:
        tmp = a.save.with_suffix(".tmp")
        tmp.write_text(json.dumps(got, indent=1))
        tmp.replace(a.save)
    return 0


if __name__ == "__main__":
    sys.exit(main())
