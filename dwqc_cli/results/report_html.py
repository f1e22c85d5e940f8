"""HTML building blocks of the report: the page's CSS, escaping, number formats and tables
whose share cells are shown in % (and coloured when they are in-band shares)."""

from __future__ import annotations

import html
from typing import Any, Iterable, Sequence

from dwqc_cli.results.story import percent

CSS = """
*{box-sizing:border-box}
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0;color:#1b263b;
background:#f4f6f8;overflow-wrap:anywhere}
header{background:#1d3557;color:#fff;padding:10px 24px}header h1{margin:0;font-size:20px}
header p{margin:2px 0 0;opacity:.85;font-size:12.5px}
nav{padding:6px 24px;background:#e9ecef;font-size:13px}nav a{margin-right:14px;color:#1d3557}
main{padding:4px 24px 40px;max-width:1400px;margin:0 auto}section{background:#fff;
border-radius:6px;padding:12px 20px;margin:12px 0;box-shadow:0 1px 3px rgba(0,0,0,.08)}
h2{margin:2px 0 8px;font-size:19px}h3{font-size:15px;margin:16px 0 6px;color:#1d3557}
table{border-collapse:collapse;font-size:12.5px;margin:6px 0 10px;max-width:100%;
overflow-wrap:break-word}
th,td{border-bottom:1px solid #dee2e6;padding:3px 8px;text-align:right;vertical-align:top}
th{background:#f1f3f5;font-weight:600}td.n{white-space:nowrap}
th:first-child,td:first-child{text-align:left}
td.good{color:#2b9348;font-weight:600}td.warn{color:#b08900;font-weight:600}
td.bad{color:#c1121f;font-weight:600}
figure{margin:8px 0 16px}.plot{width:100%;min-height:200px}
figcaption{font-size:12px;color:#555;margin-top:2px}dl{display:grid;
grid-template-columns:max-content minmax(0,1fr);gap:2px 14px;font-size:13px;margin:4px 0}
dt{font-weight:600}dd{margin:0}
.note{color:#8a5a00;font-size:12.5px}
.headline{border-left:6px solid #1d3557}.headline h2{font-size:21px}
.lede{font-size:21px;line-height:1.35;margin:2px 0 6px;font-weight:600;color:#1d3557}
.context{font-size:13.5px;line-height:1.45;margin:2px 0 10px;color:#343a40;max-width:90em}
.alarm{background:#c1121f;color:#fff;font-weight:600;font-size:16px;border-radius:4px;
padding:8px 12px;margin:4px 0 10px}
.cards{display:grid;grid-template-columns:repeat(auto-fit,minmax(148px,1fr));gap:10px;
margin:6px 0 10px}
.card{background:#f1f3f5;border-radius:6px;padding:8px 12px;border-top:3px solid transparent}
.card b{display:block;font-size:23px;line-height:1.15}.card span{font-size:12px;color:#495057}
.card.good b{color:#2b9348}.card.warn b{color:#b08900}.card.bad b{color:#c1121f}
.card.base b{color:#6c757d}.card.cost b{color:#1d3557}
.card.flagged{background:#fdecec;border-top-color:#c1121f}
.card em.flag{display:block;font-style:normal;font-size:12px;font-weight:600;color:#c1121f}
ol.timeline{list-style:none;padding:0;margin:2px 0 6px;font-size:13px;columns:2;
column-gap:28px}
ol.timeline li{padding:1px 0;break-inside:avoid}ol.timeline time{display:inline-block;
min-width:4.2em;font-weight:600;font-variant-numeric:tabular-nums;color:#1d3557}
ul.against{font-size:14px;margin:2px 0 10px}
details{margin:10px 0}summary{cursor:pointer;font-weight:600;color:#1d3557}
.explain{background:#fff8e1;border-radius:4px;padding:6px 10px;font-size:13px;max-width:90em}
"""



def esc_html(x: Any) -> str:
    return html.escape(str(x), quote=True)


def fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if v != v:
            return "–"
        if v == 0:
            return "0"
        if abs(v) >= 1000 or abs(v) < 1e-3:
            return f"{v:.{digits}g}"
        return f"{v:.{digits}f}".rstrip("0").rstrip(".") if abs(v) < 1 else f"{v:.{digits}g}"
    if isinstance(v, (list, tuple)):
        return ", ".join(fmt(x, digits) for x in v)
    if isinstance(v, dict):
        return ", ".join(f"{k}: {fmt(x, digits)}" for k, x in v.items())
    return str(v)


def share_class(v: Any) -> str:
    if not isinstance(v, (int, float)) or v != v:
        return ""
    return "good" if v >= 0.99 else ("warn" if v >= 0.9 else "bad")


class Share(float):
    """A 0..1 share of the evaluation window in band: shown in %, its cell coloured
    (>= 99 % good, >= 90 % warning, else bad)."""


class Pct(float):
    """A 0..1 share shown in %, not coloured (e.g. the share below the band)."""


def cell_text(cell: Any) -> tuple[str, str]:
    """A cell's class and text: shares in % (coloured when in-band shares), numbers kept on
    one line (class ``n``), text free to wrap."""
    if isinstance(cell, Share):
        return f"n {share_class(cell)}".strip(), percent(float(cell))
    if isinstance(cell, Pct):
        return "n", percent(float(cell))
    if isinstance(cell, (int, float)) and not isinstance(cell, bool):
        return "n", fmt(cell)
    return "", fmt(cell)


def table(head: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    out = ["<table><thead><tr>", *(f"<th>{esc_html(h)}</th>" for h in head), "</tr></thead><tbody>"]
    for row in rows:
        out.append("<tr>")
        for cell in row:
            cls, text = cell_text(cell)
            out.append(f'<td class="{cls}">' if cls else "<td>")
            out.append(esc_html(text))
            out.append("</td>")
        out.append("</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def share(v: Any) -> Any:
    return Share(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v


def pct(v: Any) -> Any:
    return Pct(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v


def figure(name: str, fig: dict | None, caption: str) -> str:
    """A figure: the div plotly.js draws into, the figure's JSON next to it (drawn by the
    page's script, :func:`dwqc_cli.results.report_plotly.scripts`) and its caption."""
    if fig is None:
        return ""
    from dwqc_cli.results.report_plotly import json_text

    n = esc_html(name)
    height = int((fig.get("layout") or {}).get("height") or 400)
    return (f'<figure data-plot="{n}"><div class="plot" id="plot-{n}" data-plot="{n}" '
            f'style="height:{height}px" role="img" aria-label="{esc_html(caption)}"></div>'
            f'<script type="application/json" data-fig="{n}">{json_text(fig)}</script>'
            f"<figcaption>{esc_html(caption)}</figcaption></figure>")
