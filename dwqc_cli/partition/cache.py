"""An on-disk cache of the default partition of a scenario, for the controllers' set-up.

Every closed-loop run with an MPC controller needs the partition of its operational states
(which boosters control which monitored nodes). That costs a hydraulic run per state plus the
tracking (about 0.5 s on the benchmark), the same every run; the answer only depends on the
.inp, the scenario's plant fields (boosters, monitored nodes, band, time, evaluation window,
faults, quality, uncertainty) and the partition / hydraulics sources. It is kept in
``.dwqc-cache/partition/<key>.pkl`` beside the scenario file (our own pickle; a file that fails
to load is ignored and rewritten). Only the default call (``partition(loaded, net)``) is cached.
"""

from __future__ import annotations

import hashlib
import json
import pickle
from pathlib import Path

from dwqc_cli import __version__
from dwqc_cli.config import LoadedScenario
from dwqc_cli.partition.core import PartitionResult, partition
from dwqc_cli.sources import sources_sha256

CACHE_DIR = ".dwqc-cache"
_PLANT_FIELDS = ("network", "time", "band", "boosters", "monitored", "evaluation", "faults",
                 "uncertainty", "quality")


_CODE_SHA = sources_sha256("partition", "hydraulics", "plant")


def partition_key(loaded: LoadedScenario, net) -> str:
    """Hash of everything the default partition depends on."""
    sc = loaded.scenario.model_dump(mode="json", include=set(_PLANT_FIELDS))
    relevant = {"inp_sha256": net.sha256, "dwqc_version": __version__, "code_sha256": _CODE_SHA,
                "scenario": sc}
    return hashlib.sha256(json.dumps(relevant, sort_keys=True, default=str).encode()).hexdigest()[:20]


def cached_partition(loaded, net) -> PartitionResult:
    """``partition(loaded, net)``, from ``.dwqc-cache/partition/`` when nothing it depends on
    changed (only for a :class:`LoadedScenario`, which knows where its file lives)."""
    if not isinstance(loaded, LoadedScenario) or getattr(net, "sha256", None) is None:
        return partition(loaded, net)
    path = (Path(loaded.path).resolve().parent / CACHE_DIR / "partition"
            / f"{partition_key(loaded, net)}.pkl")
    try:
        got = pickle.loads(path.read_bytes())
        if isinstance(got, PartitionResult):
            return got
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError, TypeError):
        pass
    res = partition(loaded, net)
    try:
        from dwqc_cli.results.rundir import atomic_write_bytes
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, pickle.dumps(res, protocol=pickle.HIGHEST_PROTOCOL))
    except OSError:
        pass          # a read-only tree still runs, just without the cache
    return res
