"""Limits checked before any work: numbers that are not finite, and runs too large for memory.

:func:`nonfinite_fields` finds every value of a validated scenario that is NaN or infinite
(``.inf``, ``1e309``): none has a meaning, and one reaching EPANET or a QP turns every result
into NaN. :func:`memory_problems` estimates the peak memory of a run's stages from its sizes
and refuses, with the estimate and the fix, a run that would need more than half the machine's
memory. The estimate (bytes):

* the closed loop's record: :func:`dwqc_cli.config.checks.run_size` (steps x series x 8);
* the forward-tracking path kernel (partition, and the identification's structure step) of
  the controllers that read it (``pi``, ``rfmpc``): while it propagates it holds, per tracking
  level, the booster-step functionals of every node: about ``nodes x boosters x steps x``
  :data:`KERNEL_BYTES_PER_SLOT`;
* the identified models of ``rfmpc`` (kept for every operational state): their terms, about
  ``monitored x boosters x steps x`` :data:`TERMS_PER_SLOT` ``x 56`` bytes per state, and one
  state's EPANET experiments, ``n_experiments x steps x nodes x 8``.

Measured (``path_kernel`` peak RSS on 20 x 20 and 30 x 30 junction grids, 4 boosters, 288
steps: 680 and 1060 bytes per node x booster x step; terms per monitored x booster x step: 0.5
on the thesis benchmark, 1.6 on Net3, 3.1-4.4 on the grids). A 10,000-junction grid with 10,000
monitored nodes is thus refused at ``validate``, where it ran out of memory after two minutes.
"""

from __future__ import annotations

import math
from typing import Any

KERNEL_BYTES_PER_SLOT = 1024
"""Peak bytes of the path kernel's propagation per node x booster x control step."""
TERMS_PER_SLOT = 4.0
"""Identified model terms per monitored node x booster x control step (grids: 3.1-4.4)."""
TERM_BYTES = 56
"""Bytes of one model term (k, row, b, d as int64; nominal, lo, hi as float64)."""


def nonfinite_fields(value: Any, where: str = "") -> list[str]:
    """Dotted locations (``faults[0].start``) of every NaN or infinite float in ``value``
    (a scenario's ``model_dump()``: dicts, lists and scalars)."""
    out: list[str] = []
    stack = [(where, value)]
    while stack:
        loc, v = stack.pop()
        if isinstance(v, float) and not math.isfinite(v):
            out.append(loc or "<top>")
        elif isinstance(v, dict):
            stack.extend((f"{loc}.{k}" if loc else str(k), x) for k, x in v.items())
        elif isinstance(v, (list, tuple)):
            stack.extend((f"{loc}[{i}]", x) for i, x in enumerate(v))
    return sorted(out)


def nonfinite_problems(scenario, file: str) -> list[str]:
    """One line per scenario value that is not a finite number."""
    return [f"{file}: {loc}: is not a finite number (NaN or infinity, e.g. 1e309 or .inf) "
            "(fix: give a finite value)" for loc in nonfinite_fields(scenario.model_dump())]


def _physical_memory() -> int | None:
    try:
        import os
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def memory_limit() -> int | None:
    """Bytes a run may use: half this machine's memory (None where it cannot be read)."""
    mem = _physical_memory()
    return mem // 2 if mem else None


def kernel_bytes(n_nodes: int, n_boosters: int, steps: int) -> float:
    """The path kernel's estimated peak (bytes) for ``steps`` control steps (run + horizon)."""
    return float(n_nodes) * n_boosters * steps * KERNEL_BYTES_PER_SLOT


def memory_estimate(scenario, network, size: tuple[int, int, int]) -> dict[str, float]:
    """Estimated peak bytes of each memory-heavy stage of a run (see the module docstring):
    ``record``, ``kernel`` (0 unless the controller reads the partition or the models) and
    ``models`` (0 unless it reads the models). ``size``: the run's (control steps, recorded
    series, record bytes) (:func:`dwqc_cli.config.checks.run_size`)."""
    steps, _series, record = size
    ctype = getattr(scenario.controller, "type", "none")
    nb, nm, nn = len(scenario.boosters), len(scenario.monitored), network.n_nodes
    est = {"record": float(record), "kernel": 0.0, "models": 0.0}
    if ctype in ("pi", "rfmpc"):
        est["kernel"] = kernel_bytes(nn, nb, steps)
    if ctype == "rfmpc":
        from dwqc_cli.config.models import PLANT_FAULTS
        n_states = 1 + sum(f.type in PLANT_FAULTS for f in scenario.faults)
        n_exp = getattr(getattr(scenario, "identification", None), "n_experiments", 32) or 32
        est["models"] = (n_states * nm * nb * steps * TERMS_PER_SLOT * TERM_BYTES
                         + float(n_exp) * steps * nn * 8)
    return est


def memory_problems(scenario, network, file: str, size: tuple[int, int, int],
                    limit: int | None = None) -> list[str]:
    """The run refused when its estimated peak (the sum of :func:`memory_estimate`'s stages)
    exceeds ``limit`` bytes (default: half the machine's memory)."""
    if limit is None:
        limit = memory_limit()
        if not limit:
            return []
    try:
        est = memory_estimate(scenario, network, size)
    except (OverflowError, ValueError, ZeroDivisionError):
        return []               # an impossible duration or step: reported by the time checks
    peak = est["record"] + est["kernel"] + est["models"]
    if peak <= limit:
        return []
    gib = 2.0 ** 30
    parts = ", ".join(f"{k} {v / gib:.1f} GiB" for k, v in est.items() if v)
    return [f"{file}: monitored: the run would need about {peak / gib:.1f} GiB of memory "
            f"({parts}; {len(scenario.monitored)} monitored nodes, {len(scenario.boosters)} "
            f"boosters, {network.n_nodes} nodes), more than the {limit / gib:.1f} GiB allowed "
            "(half this machine's memory) (fix: fewer monitored nodes or boosters, a longer "
            "time.control_step or a shorter time.duration, or split the network)"]
