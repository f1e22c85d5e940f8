"""An on-disk cache of the default partition of a scenario, for the controllers' set-up.

Every closed-loop run with an MPC controller needs the partition of its operational states
(which boosters control which monitored nodes). That costs a hydraulic run per state plus the
tracking (about 0.5 s on the benchmark), the same every run; the answer only depends on the
.inp, the scenario's plant fields (boosters, monitored nodes, band, time, evaluation window,
faults, quality; not the uncertainty: the predicted hydraulics are nominal) and the partition / hydraulics / plant sources. It is kept as
data (``partition.json`` + ``arrays.npz``, no pickle) in a verified entry
``.dwqc-cache/partition/<key>/`` beside the scenario file (:mod:`dwqc_cli.io.cache`: a corrupt
or foreign entry is discarded with a notice and rebuilt). Only the default call
(``partition(loaded, net)``) is cached.
"""

from __future__ import annotations

from pathlib import Path

from dwqc_cli._version import __version__
from dwqc_cli.config import LoadedScenario
from dwqc_cli.io.cache import discard, make_key, open_entry, put_entry
from dwqc_cli.io.codec import CodecError, dumps, loads
from dwqc_cli.partition.zones import PartitionResult, StatePartition, Thresholds
from dwqc_cli.sources import sources_sha256

CACHE_DIR = ".dwqc-cache"
_PLANT_FIELDS = ("network", "time", "band", "boosters", "monitored", "evaluation", "faults",
                 "quality")
_ALLOWED = {f"{c.__module__}.{c.__qualname__}": c
            for c in (PartitionResult, StatePartition, Thresholds)}

_CODE_SHA = sources_sha256("partition", "hydraulics", "plant")


def partition_key(loaded: LoadedScenario, net) -> str:
    """Hash of everything the default partition depends on."""
    sc = loaded.scenario.model_dump(mode="json", include=set(_PLANT_FIELDS))
    if loaded.scenario.hydraulics.demand_model != "DDA":   # (DDA: the keys of before)
        sc["hydraulics"] = loaded.scenario.hydraulics.model_dump(mode="json")
    return make_key({"kind": "partition", "inp_sha256": net.sha256, "dwqc_version": __version__,
                     "code_sha256": _CODE_SHA, "scenario": sc})


def entry_dir(loaded: LoadedScenario, net) -> Path:
    return (Path(loaded.path).resolve().parent / CACHE_DIR / "partition"
            / partition_key(loaded, net))


def _read(d: Path, net) -> PartitionResult | None:
    try:
        got = loads((d / "partition.json").read_bytes(), (d / "arrays.npz").read_bytes(),
                    _ALLOWED, refs={"network": net})
    except (OSError, CodecError, TypeError, ValueError, RecursionError) as exc:
        discard(d, f"cannot be read ({type(exc).__name__})")
        return None
    if not isinstance(got, PartitionResult):
        discard(d, "does not hold a partition")
        return None
    return got


def cached_partition(loaded, net, states=None) -> PartitionResult:
    """``partition(loaded, net)``, from ``.dwqc-cache/partition/`` when nothing it depends on
    changed (only for a :class:`LoadedScenario`, which knows where its file lives).
    ``states``: the scenario's operational states (``hydraulics.operational_states``), or a
    callable giving them, used only when the partition has to be computed."""
    from dwqc_cli.partition.core import partition   # only when it has to be computed

    if callable(states):
        get_states = states
    else:
        def get_states():
            return states
    if not isinstance(loaded, LoadedScenario) or getattr(net, "sha256", None) is None:
        return partition(loaded, net, states=get_states())
    d = entry_dir(loaded, net)
    key = d.name
    if open_entry(d, key) is not None:
        got = _read(d, net)
        if got is not None:
            return got
    res = partition(loaded, net, states=get_states())
    text, npz = dumps(res, refs={"network": net})

    def write(staging: Path) -> None:
        (staging / "partition.json").write_bytes(text)
        (staging / "arrays.npz").write_bytes(npz)

    put_entry(d, key, write)        # None on a read-only tree: runs still work, uncached
    return res
