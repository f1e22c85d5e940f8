"""Chlorine set-up of a generated scenario: keep the .inp's when it is real and fits the band,
replace what does not, and say why (each decision a YAML comment, each conflict a warning).

    chlorine_setup(net, band) -> ChlorineSetup (.quality dict or None, .notes, .warnings)

* **Real chlorine** means: the .inp's quality is CHEMICAL, some pipe or tank decays it (bulk,
  wall or tank coefficient non-zero) and some chlorine enters (a source, or a reservoir or tank
  with initial quality > 0). A declared-but-empty section (zero decay, zero initial quality, no
  source: Anytown, BWSN Network 1) counts as none and gets the defaults.
* **Defaults**: first-order bulk ``DEFAULT_BULK_PER_DAY`` 1/day, wall ``DEFAULT_WALL_M_PER_DAY``
  m/day (ft/day for US units), every reservoir a CONCEN source at the band centre, initial
  quality the band centre everywhere (shortens the start-up transient).
* **A band the boosters can reach**: SETPOINT boosters only add chlorine. When the network's
  own chlorine (a reservoir's quality, a tank's initial quality or a source) exceeds the band's
  high, every such source is overridden to the band centre (reservoirs get a CONCEN source) and
  the initial quality set to it, with a warning that gives the numbers (Net1: reservoir 9 at
  1.0 mg/L under a 0.2-0.4 band). Initial quality above the high elsewhere is reset the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dwqc_cli.plant import Network

DEFAULT_BULK_PER_DAY = -0.5
DEFAULT_WALL_M_PER_DAY = -0.05
M_TO_FT = 3.28084


@dataclass
class ChlorineSetup:
    quality: dict | None          # the scenario's quality section (None: keep the .inp's)
    source_mg_L: float            # highest uncontrolled chlorine entering after the set-up
    added: bool                   # the .inp had no real chlorine
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def _decays(net: Network) -> bool:
    """True when some pipe or tank decays the .inp's chemical (bulk, wall or tank
    coefficient non-zero)."""
    return bool(np.any(net.kbulk != 0) or np.any(net.kwall != 0)
                or any(v != 0 for v in net.tank_bulk.values()))


def has_real_chlorine(net: Network) -> tuple[bool, str]:
    """(real, why) -- see the module docstring."""
    if not net.has_chlorine:
        return False, "the .inp has no chlorine (quality is not CHEMICAL)"
    decay = _decays(net)
    store = [i for i, t in enumerate(net.node_types) if t in ("reservoir", "tank")]
    enters = bool(any(v[1] > 0 for v in net.sources.values())
                  or any(net.initial_quality[i] > 0 for i in store))
    if not enters and not decay:
        return False, ("the .inp declares chlorine with zero decay, zero initial quality and no "
                       "source (counted as none)")
    if not enters:
        return False, "the .inp's chlorine has no source and zero initial quality at its reservoirs"
    return True, "the .inp's own chlorine set-up (decay, sources, initial quality)"


def _not_like_chlorine(net: Network) -> list[str]:
    """Warnings for a kept .inp chemical that does not behave as chlorine: no decay anywhere
    (chlorine always decays; a conservative substance never leaves the band it starts in),
    or a name that is not chlorine's."""
    out = []
    name = (net.quality_name or "").strip()
    if not _decays(net):
        out.append(f"the .inp's chemical{' ' + repr(name) if name else ''} does not decay "
                   "(bulk, wall and tank coefficients all 0): it is kept as written, so the "
                   "results are those of a conservative substance; for chlorine give the "
                   f"scenario quality: {{bulk_coeff: {DEFAULT_BULK_PER_DAY}, wall_coeff: "
                   f"{DEFAULT_WALL_M_PER_DAY * (1.0 if net.si else M_TO_FT):.4g}}} (1/day, "
                   f"{'m' if net.si else 'ft'}/day) or your measured coefficients")
    elif name and not any(w in name.lower() for w in ("chlor", "cl")):
        out.append(f"the .inp's chemical is named {name!r}, not chlorine: its decay and "
                   "sources are kept as chlorine's; check them (scenario quality:)")
    return out


def _own_levels(net: Network) -> dict[str, float]:
    """Chlorine each reservoir, tank and source node brings in (mg/L)."""
    out = {}
    for i, (nid, t) in enumerate(zip(net.node_ids, net.node_types)):
        if t in ("reservoir", "tank"):
            out[nid] = float(net.initial_quality[i])
    for nid, (typ, strength, _pat) in net.sources.items():
        if typ != "MASS":
            out[nid] = strength if net.node_type(nid) == "reservoir" else max(
                strength, out.get(nid, 0.0))
    return out


def chlorine_setup(net: Network, band: tuple[float, float], *,
                   boosters: tuple[str, ...] = ()) -> ChlorineSetup:
    """The quality section for a scenario of ``net`` under ``band`` (mg/L)."""
    low, high = band
    centre = round((low + high) / 2, 6)
    reservoirs = [nid for nid, t in zip(net.node_ids, net.node_types) if t == "reservoir"]
    real, why = has_real_chlorine(net)
    if not real:
        wall = DEFAULT_WALL_M_PER_DAY * (1.0 if net.si else M_TO_FT)
        q = {"bulk_coeff": DEFAULT_BULK_PER_DAY, "wall_coeff": round(wall, 6),
             "initial": centre,
             "sources": [{"node": r, "type": "CONCEN", "value": centre} for r in reservoirs]}
        note = (f"Chlorine: {why}; defaults added: bulk {DEFAULT_BULK_PER_DAY} 1/day, wall "
                f"{q['wall_coeff']} {'m' if net.si else 'ft'}/day, reservoirs "
                f"{', '.join(reservoirs) or '(none)'} at the band centre {centre} mg/L, initial "
                f"{centre} mg/L everywhere.")
        return ChlorineSetup(quality=q, source_mg_L=centre if reservoirs else 0.0, added=True,
                             notes=[note])
    own = {n: v for n, v in _own_levels(net).items() if n not in boosters}
    warns = _not_like_chlorine(net)
    too_high = {n: v for n, v in own.items() if v > high + 1e-9}
    init_high = float(np.max(net.initial_quality)) > high + 1e-9
    if not too_high and not init_high:
        return ChlorineSetup(quality=None, source_mg_L=max(own.values(), default=0.0),
                             added=False, notes=[f"Chlorine: {why}, kept (it enters at "
                                                 f"{max(own.values(), default=0.0):g} mg/L max, "
                                                 f"within the band's high {high:g})."],
                             warnings=warns)
    q: dict = {"initial": centre, "sources": []}
    notes = []
    if too_high:
        for n in sorted(too_high):
            typ = net.sources.get(n, ("CONCEN",))[0] if net.node_type(n) != "reservoir" else "CONCEN"
            if net.node_type(n) == "tank" and n not in net.sources:
                continue        # a tank without a source: its initial quality is reset below
            q["sources"].append({"node": n, "type": typ if typ != "MASS" else "CONCEN",
                                 "value": centre})
        lst = ", ".join(f"{n} {v:g}" for n, v in sorted(too_high.items()))
        warns.append(f"the network's own chlorine exceeds the band's high {high:g} mg/L "
                     f"({lst} mg/L): SETPOINT boosters only add chlorine, so that band is out "
                     f"of reach; the sources are overridden to the band centre {centre:g} mg/L "
                     f"(edit quality: to keep the .inp's)")
    notes.append(f"Chlorine: {why}, decay kept; sources above the band's high set to "
                 f"{centre:g} mg/L and initial quality {centre:g} mg/L everywhere (the .inp's "
                 f"max {float(np.max(net.initial_quality)):g}).")
    kept = {n: v for n, v in own.items() if n not in too_high}
    src = max([centre if too_high else 0.0, *kept.values()], default=centre)
    return ChlorineSetup(quality=q, source_mg_L=src, added=False, notes=notes, warnings=warns)
