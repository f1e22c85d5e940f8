"""Static facts about a network, read once from its .inp through EPANET.

:class:`Network` is plain data (NumPy arrays indexed 0..n-1 in EPANET's order) that every other
stage uses instead of talking to EPANET: ids, topology, pipe geometry, decay coefficients,
sources, coordinates, time settings and units.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

import epanet.toolkit as en

from dwqc_cli.plant.finite import check_finite
from dwqc_cli.plant._toolkit import ArrayReader, open_project

NODE_TYPES = {en.JUNCTION: "junction", en.RESERVOIR: "reservoir", en.TANK: "tank"}
LINK_TYPES = {en.CVPIPE: "pipe", en.PIPE: "pipe", en.PUMP: "pump", en.PRV: "valve", en.PSV: "valve",
              en.PBV: "valve", en.FCV: "valve", en.TCV: "valve", en.GPV: "valve"}
SOURCE_TYPES = {en.CONCEN: "CONCEN", en.MASS: "MASS", en.SETPOINT: "SETPOINT",
                en.FLOWPACED: "FLOWPACED"}
FLOW_UNITS = {en.CFS: "CFS", en.GPM: "GPM", en.MGD: "MGD", en.IMGD: "IMGD", en.AFD: "AFD",
              en.LPS: "LPS", en.LPM: "LPM", en.MLD: "MLD", en.CMH: "CMH", en.CMD: "CMD"}
US_UNITS = {"CFS", "GPM", "MGD", "IMGD", "AFD"}
# flow unit -> m^3/s
FLOW_TO_M3S = {"CFS": 0.0283168, "GPM": 6.30902e-5, "MGD": 0.0438126, "IMGD": 0.0526168,
               "AFD": 0.0142764, "LPS": 1e-3, "LPM": 1.0 / 60000, "MLD": 1.0 / 86.4,
               "CMH": 1.0 / 3600, "CMD": 1.0 / 86400}


@dataclass(frozen=True, eq=False)
class Network:
    """An EPANET network as arrays. Lengths in ft (US units) or m (SI), diameters in inches or mm,
    flows in ``flow_units``, decay coefficients per day as in the .inp."""

    path: Path
    sha256: str
    node_ids: tuple[str, ...]
    node_types: tuple[str, ...]
    elevation: np.ndarray
    base_demand: np.ndarray
    coords: np.ndarray  # (n, 2); NaN where the .inp has none
    link_ids: tuple[str, ...]
    link_types: tuple[str, ...]
    link_nodes: np.ndarray  # (m, 2) 0-based node indices, start -> end
    length: np.ndarray
    diameter: np.ndarray
    kbulk: np.ndarray
    kwall: np.ndarray
    initial_status: np.ndarray  # 1 open, 0 closed
    initial_quality: np.ndarray
    sources: dict[str, tuple[str, float, int]]  # node -> (type, strength, pattern index)
    tank_bulk: dict[str, float]
    flow_units: str
    quality_type: int  # 0 none, 1 chemical, 2 age, 3 trace
    quality_name: str
    quality_units: str
    duration_s: float
    hydraulic_step_s: float
    quality_step_s: float
    pattern_step_s: float
    report_step_s: float
    # tank -> (min level, max level) above its elevation, ft or m (EPANET closes its pipes
    # when it is empty or full)
    tank_levels: dict[str, tuple[float, float]] = field(default_factory=dict)
    _index: dict[str, int] = field(default_factory=dict, repr=False)
    _lindex: dict[str, int] = field(default_factory=dict, repr=False)
    # [OPTIONS] relative to water/chlorine (1.0 = 1.1e-5 ft^2/s, 1.3e-8 ft^2/s) and reaction orders
    viscosity: float = 1.0
    diffusivity: float = 1.0
    bulk_order: float = 1.0
    wall_order: float = 1.0
    tank_order: float = 1.0
    # [OPTIONS] TOLERANCE: EPANET merges a pipe's new water into its last segment when the two
    # differ by less (mg/L)
    quality_tolerance: float = 0.01

    @property
    def n_nodes(self) -> int:
        return len(self.node_ids)

    @property
    def n_links(self) -> int:
        return len(self.link_ids)

    @property
    def si(self) -> bool:
        return self.flow_units not in US_UNITS

    @property
    def pressure_units(self) -> str:
        return "m" if self.si else "psi"

    @property
    def length_units(self) -> str:
        return "m" if self.si else "ft"

    def node_index(self, node_id: str) -> int:
        return self._index[node_id]

    def link_index(self, link_id: str) -> int:
        return self._lindex[link_id]

    def has_node(self, node_id: str) -> bool:
        return node_id in self._index

    def has_link(self, link_id: str) -> bool:
        return link_id in self._lindex

    def node_type(self, node_id: str) -> str:
        return self.node_types[self._index[node_id]]

    def link_type(self, link_id: str) -> str:
        return self.link_types[self._lindex[link_id]]

    def link_ends(self, link_id: str) -> tuple[str, str]:
        a, b = self.link_nodes[self._lindex[link_id]]
        return self.node_ids[a], self.node_ids[b]

    @property
    def has_chlorine(self) -> bool:
        return self.quality_type == 1

    @property
    def pipe_mask(self) -> np.ndarray:
        return np.array([t == "pipe" for t in self.link_types])


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_network(path: str | Path) -> Network:
    """Read ``path`` (an .inp) into a :class:`Network`; cached per (path, content hash)."""
    path = Path(path).resolve()
    if not path.is_file():
        from dwqc_cli.errors import NetworkError
        raise NetworkError("network file not found", file=str(path),
                           fix="check 'network:' in the scenario (relative to the scenario file)")
    return _read_network(path, file_sha256(path))


def _reaction_options(ph) -> dict[str, float]:
    out = {}
    for name, code in (("viscosity", en.SP_VISCOS), ("diffusivity", en.SP_DIFFUS),
                       ("bulk_order", en.BULKORDER), ("wall_order", en.WALLORDER),
                       ("tank_order", en.TANKORDER)):
        try:
            out[name] = float(en.getoption(ph, code))
        except Exception:  # noqa: BLE001 - older toolkit without the option
            pass
    return out


@lru_cache(maxsize=16)
def _read_network(path: Path, sha: str) -> Network:
    with open_project(path) as ph:
        n = en.getcount(ph, en.NODECOUNT)
        m = en.getcount(ph, en.LINKCOUNT)
        nodes = ArrayReader(ph, n, nodes=True)
        links = ArrayReader(ph, m, nodes=False)
        node_ids = tuple(en.getnodeid(ph, i) for i in range(1, n + 1))
        node_types = tuple(NODE_TYPES[en.getnodetype(ph, i)] for i in range(1, n + 1))
        coords = np.full((n, 2), np.nan)
        for i in range(n):
            try:
                coords[i] = en.getcoord(ph, i + 1)
            except Exception:  # noqa: BLE001 - no coordinate for this node
                pass
        link_ids = tuple(en.getlinkid(ph, j) for j in range(1, m + 1))
        link_types = tuple(LINK_TYPES[en.getlinktype(ph, j)] for j in range(1, m + 1))
        link_nodes = np.array([en.getlinknodes(ph, j) for j in range(1, m + 1)], dtype=np.int64) - 1
        sources: dict[str, tuple[str, float, int]] = {}
        for i in range(n):
            try:
                strength = en.getnodevalue(ph, i + 1, en.SOURCEQUAL)
                pat = int(en.getnodevalue(ph, i + 1, en.SOURCEPAT))
            except Exception:  # noqa: BLE001 - error 240: the node has no source
                continue
            if strength > 0 or pat > 0:
                stype = SOURCE_TYPES[int(en.getnodevalue(ph, i + 1, en.SOURCETYPE))]
                sources[node_ids[i]] = (stype, float(strength), pat)
        tank_bulk = {node_ids[i]: float(en.getnodevalue(ph, i + 1, en.TANK_KBULK))
                     for i in range(n) if node_types[i] == "tank"}
        tank_levels = {node_ids[i]: (float(en.getnodevalue(ph, i + 1, en.MINLEVEL)),
                                     float(en.getnodevalue(ph, i + 1, en.MAXLEVEL)))
                       for i in range(n) if node_types[i] == "tank"}
        qinfo = en.getqualinfo(ph)
        net = Network(
            path=path, sha256=sha, node_ids=node_ids, node_types=node_types,
            elevation=nodes(en.ELEVATION), base_demand=nodes(en.BASEDEMAND), coords=coords,
            link_ids=link_ids, link_types=link_types, link_nodes=link_nodes,
            length=links(en.LENGTH), diameter=links(en.DIAMETER), kbulk=links(en.KBULK),
            kwall=links(en.KWALL), initial_status=links(en.INITSTATUS),
            initial_quality=nodes(en.INITQUAL), sources=sources, tank_bulk=tank_bulk,
            tank_levels=tank_levels,
            flow_units=FLOW_UNITS[en.getflowunits(ph)], quality_type=int(qinfo[0]),
            quality_name=str(qinfo[1]), quality_units=str(qinfo[2]),
            duration_s=float(en.gettimeparam(ph, en.DURATION)),
            hydraulic_step_s=float(en.gettimeparam(ph, en.HYDSTEP)),
            quality_step_s=float(en.gettimeparam(ph, en.QUALSTEP)),
            pattern_step_s=float(en.gettimeparam(ph, en.PATTERNSTEP)),
            report_step_s=float(en.gettimeparam(ph, en.REPORTSTEP)),
            _index={k: i for i, k in enumerate(node_ids)},
            _lindex={k: j for j, k in enumerate(link_ids)},
            quality_tolerance=float(en.getoption(ph, en.TOLERANCE)),
            **_reaction_options(ph),
        )
    check_finite(path, path.read_bytes().decode("utf-8", "replace"),      # (plant/finite.py)
                 {"length": net.length, "diameter": net.diameter, "elevation": net.elevation,
                  "base demand": net.base_demand, "bulk coefficient": net.kbulk,
                  "wall coefficient": net.kwall, "initial quality": net.initial_quality})
    return net


def quality_tolerance(quality, net: Network) -> float:
    """EPANET's quality tolerance of a plant.

    Parameters
    ----------
    quality : dwqc_cli.config.models.Quality or None
        The scenario's ``quality`` section.
    net : Network
        The network (its .inp's ``[OPTIONS] TOLERANCE``).

    Returns
    -------
    float
        mg/L: the section's ``tolerance``, else the .inp's (EPANET merges water that differs
        from a pipe's last segment by less into that segment).
    """
    if quality is not None and quality.tolerance is not None:
        return float(quality.tolerance)
    return float(net.quality_tolerance)
