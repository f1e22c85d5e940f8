"""Quality runs that share one hydraulic solution.

Experiments that differ only in what the boosters inject (and in decay coefficients) have the
same hydraulics: the first is run in full with its hydraulics kept
(``EpanetPlant(..., save_hydraulics=True)`` then :func:`save_hydraulics`), the others read them
from that file and run EPANET's quality solver alone (:class:`QualityOnlyPlant`, about half the
time of a full run). EPANET's hydraulics file holds single-precision flows: the chlorine of a
quality-only run differs from the full run's by about 1e-7 mg/L.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import epanet.toolkit as en

from dwqc_cli.config.models import Scenario
from dwqc_cli.errors import PlantError
from dwqc_cli.plant._toolkit import call
from dwqc_cli.plant.epanet_plant import EpanetPlant
from dwqc_cli.plant.network import Network


def save_hydraulics(plant: EpanetPlant, path: str | Path) -> None:
    """Write the hydraulics of ``plant`` (made with ``save_hydraulics=True`` and run to its
    end, still open) to ``path``, EPANET's binary hydraulics file. (EPANET keeps the file
    only once its hydraulics have reached the end: the closing step is taken here.)"""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        while True:
            tstep = call(en.nextH, plant.ph, what="finishing the hydraulics")
            if not tstep or tstep <= 0:
                break
            call(en.runH, plant.ph, what="finishing the hydraulics")
    call(en.savehydfile, plant.ph, str(path), what="saving the hydraulics")


def shares_hydraulics(scenarios: list[Scenario]) -> bool:
    """True when every scenario has the hydraulics of the first: the same network, run time,
    hydraulic options and faults, and no demand noise (decay perturbations may differ)."""
    if not scenarios:
        return False
    a = scenarios[0]
    return all(s.uncertainty.demand == 0 and s.network == a.network and s.time == a.time
               and s.hydraulics == a.hydraulics and s.faults == a.faults for s in scenarios)


class QualityOnlyPlant(EpanetPlant):
    """:class:`EpanetPlant` whose hydraulics come from ``hydraulics_file`` (written by
    :func:`save_hydraulics` for a scenario with the same hydraulics, :func:`shares_hydraulics`):
    only the quality solver runs. Faults and demand noise are in the file (not switched here);
    the boosters are driven as in the full plant. For :meth:`step_quality` (chlorine at every
    node); the other measurements are the file's hydraulics."""

    def __init__(self, scenario: Scenario, network: Network | None = None, *,
                 hydraulics_file: str | Path, record_warnings: bool = True):
        super().__init__(scenario, network, drive_boosters=True, record_warnings=record_warnings)
        self._hyd_file = Path(hydraulics_file)

    def _open_solvers(self) -> None:
        call(en.usehydfile, self.ph, str(self._hyd_file), what="reading the hydraulics file")
        call(en.openQ, self.ph, what="opening water quality")
        call(en.initQ, self.ph, 0, what="initialising water quality")

    def _solve_at(self, t: float) -> float:
        try:
            return float(en.runQ(self.ph))
        except Warning:
            return t
        except Exception as exc:  # noqa: BLE001
            raise PlantError(f"EPANET water quality failed at t={t:g} s: {exc}") from None

    def _next_step(self) -> float:
        return en.nextQ(self.ph)


def scratch_dir() -> Path:
    """A new private directory for a run's files, removed with this process's EPANET
    directories if the caller cannot (it is named like them)."""
    import os
    import tempfile

    from dwqc_cli.plant._toolkit import TMP_PREFIX
    return Path(tempfile.mkdtemp(prefix=f"{TMP_PREFIX}{os.getpid()}-"))
