"""A small SVG writer for the report's figures: plain text built with numpy, no plotting library.

Coordinates are SVG pixels (96 per inch, y pointing down), written with one decimal. An
:class:`Axes` maps data (x: hours on every time axis; y: mg/L, a share or a count) to its
pixel box; data drawn in it is clipped to the box. Font sizes are in px. Every text passes
through :func:`esc` (XML escaping). A figure is a list of SVG fragments that :func:`document`
wraps into one standalone ``<svg>`` file (UTF-8 bytes), which the report embeds as an
``<img>`` — an image document, so nothing in it can run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

FONT = "DejaVu Sans, Verdana, Helvetica, Arial, sans-serif"
INK = "#212529"


def esc(text: object) -> str:
    """``text`` escaped for SVG text and attribute values."""
    return (str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
            .replace('"', "&quot;"))


def f1(v: float) -> str:
    """One pixel coordinate with one decimal ("-0.0" written as "0.0")."""
    s = f"{v:.1f}"
    return "0.0" if s == "-0.0" else s


@dataclass(frozen=True)
class Axes:
    """A panel: its pixel box (left, top, width, height in px), its data limits and the id of
    its clip path."""

    left: float
    top: float
    width: float
    height: float
    x0: float
    x1: float
    y0: float
    y1: float
    ident: str

    def sx(self, x) -> np.ndarray:
        """Data x -> pixel x."""
        span = (self.x1 - self.x0) or 1.0
        return self.left + (np.asarray(x, dtype=float) - self.x0) / span * self.width

    def sy(self, y) -> np.ndarray:
        """Data y -> pixel y (up in data is up on the page)."""
        span = (self.y1 - self.y0) or 1.0
        return self.top + self.height - (np.asarray(y, dtype=float) - self.y0) / span * self.height


def clipped(ax: Axes, parts: Iterable[str]) -> str:
    """``parts`` in a group clipped to the axes' box (the clip path defined with it)."""
    return (f'<clipPath id="{ax.ident}"><rect x="{f1(ax.left)}" y="{f1(ax.top)}" '
            f'width="{f1(ax.width)}" height="{f1(ax.height)}"/></clipPath>'
            f'<g clip-path="url(#{ax.ident})">{"".join(parts)}</g>')


def _stroke(color: str, width: float, dash: str | None, opacity: float | None) -> str:
    out = f'fill="none" stroke="{color}" stroke-width="{width:g}"'
    if dash:
        out += f' stroke-dasharray="{dash}"'
    if opacity is not None:
        out += f' stroke-opacity="{opacity:g}"'
    return out


_PAIR = "{:.1f},{:.1f}".format


def points(px: np.ndarray, py: np.ndarray) -> str:
    """``x,y x,y ...`` of pixel arrays (pixels past +-1e5 are held there)."""
    px = np.clip(px, -1e5, 1e5)
    py = np.clip(py, -1e5, 1e5)
    return " ".join(map(_PAIR, px.tolist(), py.tolist()))


def polyline(ax: Axes, x, y, color: str, width: float = 1.2, dash: str | None = None,
             cls: str = "series", opacity: float | None = None) -> str:
    """A line through the data points, one ``<polyline>`` per run of finite values (a gap at
    every NaN)."""
    px, py = ax.sx(x), ax.sy(y)
    ok = np.isfinite(px) & np.isfinite(py)
    if not ok.any():
        return ""
    style = _stroke(color, width, dash, opacity)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], ok.astype(np.int8), [0]))))
    out = []
    for a, b in zip(edges[::2], edges[1::2]):
        out.append(f'<polyline class="{cls}" {style} stroke-linejoin="round" '
                   f'points="{points(px[a:b], py[a:b])}"/>')
    return "".join(out)


def step_xy(t, u) -> tuple[np.ndarray, np.ndarray]:
    """Points of a step line where each value holds until the next time (``where="post"``):
    2n-1 points for n values."""
    t = np.asarray(t, dtype=float)
    u = np.asarray(u, dtype=float)
    if t.size < 2:
        return t, u
    return np.repeat(t, 2)[1:], np.repeat(u, 2)[:-1]


def rect(x: float, y: float, w: float, h: float, fill: str, opacity: float | None = None,
         cls: str | None = None, stroke: str | None = None) -> str:
    """A pixel rectangle."""
    extra = f' class="{cls}"' if cls else ""
    if opacity is not None:
        extra += f' fill-opacity="{opacity:g}"'
    if stroke:
        extra += f' stroke="{stroke}"'
    return (f'<rect{extra} x="{f1(x)}" y="{f1(y)}" width="{f1(max(w, 0.0))}" '
            f'height="{f1(max(h, 0.0))}" fill="{fill}"/>')


def hspan(ax: Axes, lo: float, hi: float, fill: str, opacity: float, cls: str) -> str:
    """A band across the axes between data y ``lo`` and ``hi`` (not clamped: the clip path
    trims it, so its y-range is the band's)."""
    top, bottom = float(ax.sy(hi)), float(ax.sy(lo))
    return rect(ax.left, top, ax.width, bottom - top, fill, opacity, cls)


def vspan(ax: Axes, x0: float, x1: float, fill: str, opacity: float, cls: str) -> str:
    """A window across the axes between data x ``x0`` and ``x1``."""
    a, b = float(ax.sx(x0)), float(ax.sx(x1))
    return rect(a, ax.top, b - a, ax.height, fill, opacity, cls)


def hline(ax: Axes, y: float, color: str, width: float = 0.9, dash: str | None = None,
          cls: str = "hline") -> str:
    """A horizontal line across the axes at data y."""
    py = f1(float(ax.sy(y)))
    return (f'<line class="{cls}" x1="{f1(ax.left)}" x2="{f1(ax.left + ax.width)}" y1="{py}" '
            f'y2="{py}" {_stroke(color, width, dash, None)}/>')


def vline(ax: Axes, x: float, color: str, width: float = 0.8, dash: str | None = None,
          cls: str = "vline", opacity: float | None = None) -> str:
    """A vertical line through the axes at data x."""
    px = f1(float(ax.sx(x)))
    return (f'<line class="{cls}" x1="{px}" x2="{px}" y1="{f1(ax.top)}" '
            f'y2="{f1(ax.top + ax.height)}" {_stroke(color, width, dash, opacity)}/>')


def text(x: float, y: float, s: object, size: float = 10.0, anchor: str = "start",
         color: str = INK, weight: str | None = None, cls: str | None = None,
         middle: bool = False) -> str:
    """Text at pixel (x, y): ``y`` is the baseline, or the middle of the line with
    ``middle``. ``anchor``: start, middle or end."""
    extra = f' class="{cls}"' if cls else ""
    if middle:
        extra += ' dominant-baseline="central"'   # so y is the tick's own pixel y
    if weight:
        extra += f' font-weight="{weight}"'
    if color != INK:
        extra += f' fill="{color}"'
    return (f'<text{extra} x="{f1(x)}" y="{f1(y)}" font-size="{size:g}" '
            f'text-anchor="{anchor}">{esc(s)}</text>')


def text_width(s: str, size: float) -> float:
    """Estimated width (px) of ``s`` at ``size`` px (no font metrics: 0.6 em a character)."""
    return 0.6 * size * len(s)


def nice_step(span: float, n: int = 4) -> float:
    """A 1-2-5 step giving about ``n`` intervals over ``span``."""
    raw = abs(span) / max(n, 1) or 1.0
    mag = 10.0 ** math.floor(math.log10(raw))
    for m in (1.0, 2.0, 5.0):
        if raw <= m * mag * (1 + 1e-9):
            return m * mag
    return 10.0 * mag


def nice_ticks(lo: float, hi: float, n: int = 4, step: float | None = None) -> list[float]:
    """Tick values at multiples of a 1-2-5 step (or ``step``) inside ``[lo, hi]``."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo] if math.isfinite(lo) else []
    step = step or nice_step(hi - lo, n)
    k0, k1 = math.ceil(lo / step - 1e-9), math.floor(hi / step + 1e-9)
    return [round(k * step, 12) for k in range(k0, k1 + 1)]


def tick_label(v: float, step: float) -> str:
    """``v`` with as many decimals as the step needs."""
    d = 0 if step >= 1 else min(6, math.ceil(-math.log10(step) - 1e-9))
    s = f"{v:.{d}f}"
    return "0" if float(s) == 0 else s


def frame(ax: Axes, xticks: Sequence[tuple[float, str]], yticks: Sequence[tuple[float, str]],
          size: float = 9.3, xlabels: bool = True, ylabels: bool = True) -> str:
    """The axes' outline, tick marks and (optionally) tick labels: ``(value, label)`` pairs
    in data units; ticks outside the limits are skipped."""
    out = [f'<rect x="{f1(ax.left)}" y="{f1(ax.top)}" width="{f1(ax.width)}" '
           f'height="{f1(ax.height)}" fill="none" stroke="#495057" stroke-width="0.8"/>']
    bottom = ax.top + ax.height
    lo_x, hi_x = sorted((ax.x0, ax.x1))
    lo_y, hi_y = sorted((ax.y0, ax.y1))
    marks = []
    for v, lab in xticks:
        if lo_x - 1e-9 <= v <= hi_x + 1e-9:
            px = f1(float(ax.sx(v)))
            marks.append(f"M{px} {f1(bottom)}v3.5")
            if xlabels:
                out.append(text(float(px), bottom + 3.5 + size, lab, size, "middle",
                                cls="xtick"))
    for v, lab in yticks:
        if lo_y - 1e-9 <= v <= hi_y + 1e-9:
            py = float(ax.sy(v))
            marks.append(f"M{f1(ax.left)} {f1(py)}h-3.5")
            if ylabels:
                out.append(text(ax.left - 5.5, py, lab, size, "end", cls="ytick", middle=True))
    if marks:
        out.append(f'<path d="{"".join(marks)}" fill="none" stroke="#495057" stroke-width="0.8"/>')
    return "".join(out)


def swatch(kind: str, x: float, y: float, color: str, dash: str | None = None,
           edge: str | None = None, width: float = 1.5, opacity: float | None = None) -> str:
    """A legend key centred at pixel (x, y): ``line``, ``rect`` (a filled box), or a marker
    (``o``, ``^``, ``s``, ``x``)."""
    if kind == "line":
        return (f'<line x1="{f1(x - 11)}" x2="{f1(x + 11)}" y1="{f1(y)}" y2="{f1(y)}" '
                f'{_stroke(color, width, dash, opacity)}/>')
    if kind == "rect":
        return rect(x - 11, y - 5, 22, 10, color, opacity, stroke=edge)
    return marker(kind, x, y, 6.0, color, edge, width if edge else None)


def marker(kind: str, x: float, y: float, r: float, fill: str, edge: str | None = None,
           lw: float | None = None, cls: str | None = None) -> str:
    """One marker of radius ``r`` px at pixel (x, y): ``o`` circle, ``^`` triangle, ``s``
    square, ``x`` cross (drawn in ``fill``)."""
    c = f' class="{cls}"' if cls else ""
    st = f' stroke="{edge}" stroke-width="{lw or 1:g}"' if edge else ""
    if kind == "o":
        return f'<circle{c} cx="{f1(x)}" cy="{f1(y)}" r="{r:g}" fill="{fill}"{st}/>'
    if kind == "^":
        pts = f"{f1(x)},{f1(y - r)} {f1(x + 0.9 * r)},{f1(y + 0.6 * r)} {f1(x - 0.9 * r)},{f1(y + 0.6 * r)}"
        return f'<polygon{c} points="{pts}" fill="{fill}"{st}/>'
    if kind == "s":
        return f'<rect{c} x="{f1(x - r)}" y="{f1(y - r)}" width="{2 * r:g}" height="{2 * r:g}" fill="{fill}"{st}/>'
    d = f"M{f1(x - r)} {f1(y - r)}L{f1(x + r)} {f1(y + r)}M{f1(x - r)} {f1(y + r)}L{f1(x + r)} {f1(y - r)}"
    return f'<path{c} d="{d}" stroke="{fill}" stroke-width="{lw or 2.5:g}"/>'


Key = tuple  # (kind, color, options dict, label)


def legend_row(keys: Sequence[Key], x: float, y: float, size: float = 10.7,
               align: str = "middle") -> str:
    """Legend keys in one row at baseline-middle ``y``, centred on pixel ``x`` (``align``
    "middle") or ending there ("end"); each key is ``(kind, color, {dash, edge, width,
    opacity}, label)``."""
    widths = [30 + text_width(k[3], size) + 12 for k in keys]
    x -= sum(widths) / 2 if align == "middle" else sum(widths)
    out = []
    for (kind, color, opt, label), w in zip(keys, widths):
        out.append(swatch(kind, x + 12, y, color, **opt))
        out.append(text(x + 28, y, label, size, middle=True))
        x += w
    return f'<g class="legend">{"".join(out)}</g>'


def legend_rows(keys: Sequence[Key], cx: float, y: float, max_width: float,
                size: float = 10.7, gap: float = 18.0) -> tuple[str, int]:
    """Legend keys in rows no wider than ``max_width`` px, each centred on pixel ``cx``, the
    first at baseline-middle ``y``; the SVG and the number of rows."""
    rows: list[list[Key]] = [[]]
    used = 0.0
    for k in keys:
        w = 30 + text_width(k[3], size) + 12
        if rows[-1] and used + w > max_width:
            rows.append([])
            used = 0.0
        rows[-1].append(k)
        used += w
    return "".join(legend_row(r, cx, y + j * gap, size) for j, r in enumerate(rows)), len(rows)


def legend_column(keys: Sequence[Key], x: float, y: float, size: float = 10.7,
                  gap: float = 18.0) -> tuple[str, float]:
    """Legend keys one per line from pixel (x, y) down (a label may hold a newline); the SVG
    and the y below the last key."""
    out = []
    for kind, color, opt, label in keys:
        lines = str(label).split("\n")
        out.append(swatch(kind, x + 12, y, color, **opt))
        for j, line in enumerate(lines):
            out.append(text(x + 30, y + j * (size + 2), line, size, middle=True))
        y += gap + (len(lines) - 1) * (size + 2)
    return f'<g class="legend">{"".join(out)}</g>', y


def vtext(x: float, y: float, s: object, size: float = 10.7) -> str:
    """Text read bottom to top, centred on pixel (x, y) (an axis label)."""
    return (f'<text transform="rotate(-90 {f1(x)} {f1(y)})" x="{f1(x)}" y="{f1(y)}" '
            f'font-size="{size:g}" text-anchor="middle">{esc(s)}</text>')


def document(width: float, height: float, parts: Iterable[str], title: str) -> bytes:
    """A standalone SVG file (UTF-8) of ``width`` x ``height`` px on a white background."""
    w, h = f"{width:.0f}", f"{height:.0f}"
    head = (f'<?xml version="1.0" encoding="UTF-8"?>\n<svg xmlns="http://www.w3.org/2000/svg" '
            f'width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="{esc(FONT)}" '
            f'fill="{INK}"><title>{esc(title)}</title><rect width="{w}" height="{h}" fill="#ffffff"/>')
    return (head + "".join(parts) + "</svg>").encode("utf-8")
