"""``dwqc export RUN_DIR --inp OUT.inp``: a run's booster schedule out to plain EPANET.

The run directory's ``scenario.resolved.yaml`` names the network and the time, quality and
hydraulics settings; ``timeseries.parquet``'s ``injection_mg_L`` rows are what each booster
applied over each control step. :func:`export_inp` writes them as one EPANET time pattern per
booster (source of the booster's type, strength 1, pattern step = control step) with the
run's duration and quality options, and a comment block naming the run
(:func:`dwqc_cli.plant.export.write_schedule_inp`). Opened in the EPANET GUI, WNTR or any
toolkit, the file replays the run's chlorine. What a plain .inp cannot hold (timed plant
faults, sensor faults, seeded demand noise) is named in the comment block and in the returned
notes.
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

import numpy as np
import pandas as pd

from dwqc_cli.errors import DwqcError
from dwqc_cli.io.outputs import check_file_target, is_dwqc_export


class ExportError(DwqcError, ValueError):
    """A run directory that cannot be exported (not a run, no schedule, a bad target)."""


def run_schedule(run_dir: Path, boosters: list[str], n_steps: int) -> np.ndarray:
    """(K, n_boosters) applied values of a run directory's ``timeseries.parquet``."""
    path = run_dir / "timeseries.parquet"
    try:
        ts = pd.read_parquet(path, columns=["time_s", "element", "variable", "value"])
    except (OSError, ValueError) as exc:
        raise ExportError(f"cannot read timeseries.parquet ({type(exc).__name__})",
                          file=str(run_dir), fix="pass a run directory written by "
                          "'dwqc simulate'") from None
    inj = ts[ts["variable"].astype(str) == "injection_mg_L"]
    wide = inj.pivot_table(index="time_s", columns="element", values="value", aggfunc="first")
    wide.columns = [str(c) for c in wide.columns]
    missing = [b for b in boosters if b not in wide.columns]
    if missing:
        raise ExportError(f"no applied values for booster(s) {', '.join(missing)}",
                          file=str(path), field="injection_mg_L",
                          fix="pass a run of a scenario with those boosters")
    if len(wide) < n_steps:
        raise ExportError(f"{len(wide)} control times recorded, the run has {n_steps} steps",
                          file=str(path), fix="re-run the scenario to its end")
    return wide[boosters].to_numpy(float)[:n_steps]


def export_inp(run_dir: str | Path, out: str | Path) -> tuple[Path, list[str]]:
    """Write the run ``run_dir``'s network with its booster schedule to ``out``.

    Parameters
    ----------
    run_dir : path
        A run directory of ``dwqc simulate`` (``scenario.resolved.yaml``,
        ``timeseries.parquet``).
    out : path
        The ``.inp`` to write (its directory must exist; replaced atomically).

    Returns
    -------
    (Path, list of str)
        ``out`` and what the file does not hold (faults, noise) — empty for a fault-free run.
    """
    from dwqc_cli.config.faults import SensorFault
    from dwqc_cli.pipeline import load_checked
    from dwqc_cli.plant.export import write_schedule_inp
    run_dir, out = Path(run_dir), Path(out)
    resolved = run_dir / "scenario.resolved.yaml"
    if not run_dir.is_dir() or not resolved.is_file():
        raise ExportError("not a dwqc run directory (no scenario.resolved.yaml)",
                          file=str(run_dir), fix="pass a run directory written by "
                          "'dwqc simulate'")
    if out.suffix.lower() != ".inp":
        raise ExportError("the target is not an .inp file", file=str(out), field="--inp",
                          fix="give a path ending in .inp")
    # a new file or one dwqc export wrote: never the user's network (nor any other file)
    check_file_target(out, owned=is_dwqc_export, what="exported .inp", field="--inp",
                      fix="give a new .inp path (e.g. runs/NAME/schedule.inp) or one 'dwqc "
                      "export' wrote")
    if not out.parent.is_dir():
        raise ExportError("its directory does not exist", file=str(out), field="--inp",
                          fix="create the directory first")
    loaded, net = load_checked(resolved)
    if out.resolve() == Path(net.path).resolve():
        raise ExportError("is the run's own network", file=str(out), field="--inp",
                          fix="give a new .inp path (e.g. runs/NAME/schedule.inp)")
    sc = loaded.scenario
    dt = float(sc.time.control_step)
    dur = float(sc.time.duration if sc.time.duration is not None else net.duration_s)
    k = int(round(dur / dt))
    schedule = run_schedule(run_dir, list(sc.booster_ids), k)
    notes = [f"fault {f.id} ({f.type}) is not in the file: plain EPANET replays the "
             "fault-free network" for f in sc.faults if not isinstance(f, SensorFault)]
    if sc.uncertainty.demand > 0 or sc.uncertainty.bulk > 0 or sc.uncertainty.wall > 0:
        notes.append("the run's plant uncertainty (seeded demand noise, decay perturbation) "
                     "is not in the file")
    comment = [
        f" dwqc export of run {run_dir.resolve().name} (scenario {sc.name or loaded.name})",
        f" written {_dt.datetime.now(_dt.timezone.utc).strftime('%Y-%m-%dT%H:%M:%SZ')} from "
        f"{run_dir.resolve()}",
        f" network {Path(net.path).name} sha256 {net.sha256}",
        f" {len(sc.boosters)} booster(s), sources with strength 1 and patterns DWQC_<node>: "
        f"the applied values, one per {dt:g} s control step, {k} steps ({dur / 3600:g} h)",
        " the network's own patterns are resampled onto the control step (same values)",
        *(f" NOTE: {n}" for n in notes),
    ]
    write_schedule_inp(sc, net, schedule, out, comment)
    return out, notes
