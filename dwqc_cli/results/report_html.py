"""HTML building blocks of the report: the page's CSS, escaping, number formats and tables
whose share cells are shown in % (and coloured when they are in-band shares)."""

from __future__ import annotations

import base64
import html
from typing import Any, Iterable, Sequence

from dwqc_cli.results.story import percent

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0;color:#1b263b;
background:#f8f9fa}
header{background:#1d3557;color:#fff;padding:14px 28px}header h1{margin:0;font-size:22px}
header p{margin:4px 0 0;opacity:.85;font-size:13px}
nav{padding:8px 28px;background:#e9ecef;font-size:13px}nav span{margin-right:14px}
main{padding:8px 28px 40px}section{background:#fff;border-radius:6px;padding:14px 20px;
margin:16px 0;box-shadow:0 1px 3px rgba(0,0,0,.08)}
h2{margin:4px 0 10px;font-size:19px}h3{font-size:15px;margin:18px 0 6px;color:#1d3557}
table{border-collapse:collapse;font-size:12.5px;margin:6px 0 10px}
th,td{border-bottom:1px solid #dee2e6;padding:3px 10px;text-align:right}
td{white-space:nowrap}
th:first-child,td:first-child{text-align:left}th{background:#f1f3f5}
td.good{color:#2b9348;font-weight:600}td.warn{color:#b08900;font-weight:600}
td.bad{color:#c1121f;font-weight:600}
figure{margin:8px 0 14px}figure img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:12px;color:#555}dl{display:grid;grid-template-columns:max-content auto;
gap:2px 14px;font-size:13px;margin:4px 0}dt{font-weight:600}dd{margin:0}
.note{color:#8a5a00;font-size:12.5px}
.headline{border-left:6px solid #1d3557}.headline h2{font-size:22px}
.lede{font-size:15px;line-height:1.45;margin:4px 0 12px;max-width:70em}
.cards{display:flex;flex-wrap:wrap;gap:12px;margin:6px 0 12px}
.card{background:#f1f3f5;border-radius:6px;padding:8px 14px;min-width:150px}
.card b{display:block;font-size:26px;line-height:1.15}.card span{font-size:12px;color:#495057}
.card.good b{color:#2b9348}.card.warn b{color:#b08900}.card.bad b{color:#c1121f}
.card.base b{color:#6c757d}
ol.timeline{list-style:none;padding:0;margin:4px 0 8px;font-size:13.5px}
ol.timeline li{padding:2px 0}ol.timeline time{display:inline-block;min-width:5.5em;
font-weight:600;font-variant-numeric:tabular-nums;color:#1d3557}
details{margin:10px 0}summary{cursor:pointer;font-weight:600;color:#1d3557}
.explain{background:#fff8e1;border-radius:4px;padding:6px 10px;font-size:13px;max-width:70em}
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
    if isinstance(cell, Share):
        return share_class(cell), percent(float(cell))
    if isinstance(cell, Pct):
        return "", percent(float(cell))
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


def figure(name: str, data: bytes | None, caption: str) -> str:
    if data is None:
        return ""
    b64 = base64.b64encode(data).decode("ascii")
    return (f'<figure data-plot="{esc_html(name)}"><img data-plot="{esc_html(name)}" alt="{esc_html(caption)}" '
            f'src="data:image/svg+xml;base64,{b64}"><figcaption>{esc_html(caption)}</figcaption></figure>')
