"""A booster schedule written into the network's .inp, so that plain EPANET replays it.

:func:`write_schedule_inp` opens the scenario's network, sets it up as the closed-loop plant
does (:func:`~dwqc_cli.plant.epanet_plant.align_time_steps`,
:func:`~dwqc_cli.plant.epanet_plant.apply_quality`,
:func:`~dwqc_cli.plant.epanet_plant.apply_demand_model`), turns each booster into a source of
its type with strength 1 and a time pattern whose factors are the applied values (pattern step
= control step), and saves the project through EPANET's own writer. EPANET has one pattern
step for every pattern, so the network's own patterns (demands, heads, prices) are resampled
onto the control step: each factor is repeated step/control-step times, which is the same
piecewise-constant pattern. The file is written under a temporary name and renamed.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np

import epanet.toolkit as en

from dwqc_cli.errors import DwqcError
from dwqc_cli.plant._toolkit import call, open_project
from dwqc_cli.plant.epanet_plant import (_SOURCE_CODE, align_time_steps, apply_demand_model,
                                         apply_quality)
from dwqc_cli.plant.network import Network


def _set_pattern(ph, index: int, values: list[float], what: str) -> None:
    buf = en.doubleArray(len(values))
    for j, v in enumerate(values):
        buf[j] = float(v)
    call(en.setpattern, ph, index, buf, len(values), what=what)


def _resample_patterns(ph, step_s: int, new_step_s: int) -> None:
    """Every pattern of the open project from ``step_s`` to ``new_step_s`` (a divisor)."""
    rep = step_s // new_step_s
    for p in range(1, int(en.getcount(ph, en.PATCOUNT)) + 1):
        n = int(en.getpatternlen(ph, p))
        vals = [float(en.getpatternvalue(ph, p, j + 1)) for j in range(n)]
        new = [v for v in vals for _ in range(rep)]
        _set_pattern(ph, p, new, "resampling a pattern")
    call(en.settimeparam, ph, en.PATTERNSTEP, new_step_s, what="setting the pattern step")


def _patterns_section(ph) -> str:
    """The [PATTERNS] section of the open project with every factor written exactly (EPANET's
    writer keeps 4 decimals: a set-point rounded so shifts which segments its quality
    tolerance merges, up to the tolerance downstream)."""
    lines = ["[PATTERNS]", ";ID              \tMultipliers"]
    for p in range(1, int(en.getcount(ph, en.PATCOUNT)) + 1):
        pid = en.getpatternid(ph, p)
        vals = [repr(float(en.getpatternvalue(ph, p, j + 1)))
                for j in range(int(en.getpatternlen(ph, p)))]
        for j in range(0, len(vals), 6):
            lines.append(f" {pid:<16}\t" + "\t".join(vals[j:j + 6]))
    return "\n".join(lines) + "\n\n"


def _with_patterns(text: str, section: str) -> str:
    """``text`` (an .inp) with its [PATTERNS] section replaced by ``section``."""
    out, skip, done = [], False, False
    for line in text.splitlines(keepends=True):
        head = line.strip().upper()
        if head.startswith("["):
            skip = head.startswith("[PATTERNS]")
            if skip and not done:
                out.append(section)
                done = True
        if not skip:
            out.append(line)
    return "".join(out) if done else "".join(out) + section


def write_schedule_inp(scenario, net: Network, schedule: np.ndarray, out: str | Path,
                       comment: list[str] | None = None) -> Path:
    """Write ``net`` with ``schedule`` as its boosters' sources to ``out``.

    Parameters
    ----------
    scenario : Scenario
        The run's scenario (boosters, time, quality and hydraulics sections).
    net : Network
        Its network.
    schedule : ndarray, shape (K, n_boosters)
        The value each booster applied over control step k (mg/L; MASS boosters mg/min),
        K = duration / control step.
    out : path
        The .inp to write (replaced atomically).
    comment : list of str, optional
        Lines written as ``;`` comments at the top of the file.

    Returns
    -------
    Path
        ``out``.
    """
    dt = int(round(float(scenario.time.control_step)))
    dur = float(scenario.time.duration if scenario.time.duration is not None else net.duration_s)
    schedule = np.asarray(schedule, dtype=float)
    out = Path(out)
    with open_project(net.path) as ph:
        align_time_steps(ph, net, dur, dt)
        apply_quality(ph, net, scenario.quality, bool(scenario.boosters))
        apply_demand_model(ph, scenario.hydraulics)
        pstep = int(en.gettimeparam(ph, en.PATTERNSTEP)) or 3600
        pstart = int(en.gettimeparam(ph, en.PATTERNSTART))
        if pstep % dt or pstart % dt:
            new = math.gcd(pstep, dt)
            if pstart % new:
                raise DwqcError(f"the pattern start ({pstart} s) is not on the control grid "
                                f"({dt} s)", file=str(net.path), field="PATTERN START",
                                fix="set [TIMES] PATTERN START to a multiple of the control step")
            if new != dt:
                raise DwqcError(f"the pattern step ({pstep} s) and the control step ({dt} s) "
                                "share no grid EPANET can hold one booster value per step on",
                                file=str(net.path), field="PATTERN STEP",
                                fix="make the control step divide the pattern step")
        _resample_patterns(ph, pstep, dt)
        lead = pstart // dt        # pattern period of t = 0 (the pattern starts that early)
        for b, bo in enumerate(scenario.boosters):
            name = f"DWQC_{bo.node}"[:31]
            call(en.addpattern, ph, name, what=f"adding pattern {name}")
            pat = int(en.getpatternindex(ph, name))
            vals = [float(schedule[0, b])] * lead + [float(v) for v in schedule[:, b]]
            _set_pattern(ph, pat, vals, f"setting pattern {name}")
            i = net.node_index(bo.node) + 1
            en.setnodevalue(ph, i, en.SOURCETYPE, _SOURCE_CODE[bo.type])
            en.setnodevalue(ph, i, en.SOURCEQUAL, 1.0)
            en.setnodevalue(ph, i, en.SOURCEPAT, pat)
        fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp",
                                   dir=str(out.parent) if str(out.parent) else ".")
        os.close(fd)
        try:
            call(en.saveinpfile, ph, tmp, what="writing the .inp")
            text = Path(tmp).read_text(encoding="utf-8", errors="replace")
            head = "".join(f";{line}\n" for line in (comment or []))
            text = _with_patterns(text, _patterns_section(ph))
            with open(tmp, "w", encoding="utf-8") as fh:
                fh.write(head + text)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, out)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    return out
