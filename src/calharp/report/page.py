"""The page's style sheet and its small HTML pieces (tables, cards)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .analysis import Diagnostic
from .figures import esc

CSS = """
:root{--fg:#1a1a1a;--mute:#555;--line:#ddd;--ok:#1a7f37;--bad:#b42318;--bg:#fff}
*{box-sizing:border-box}
body{margin:0;color:var(--fg);background:var(--bg);
 font:15px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,"Helvetica Neue",Arial,sans-serif}
header{position:sticky;top:0;z-index:2;background:#f6f8fa;border-bottom:1px solid var(--line);
 padding:6px 14px;display:flex;flex-wrap:wrap;align-items:baseline;gap:4px 18px}
header h1{font-size:1.15em;margin:0}
nav a{margin-right:12px;color:#0b57d0;text-decoration:none}
main{max-width:1180px;margin:0 auto;padding:8px 14px 40px}
h2{font-size:1.3em;border-bottom:2px solid var(--line);padding-bottom:2px;margin-top:1.6em}
h3{font-size:1.08em;margin:1.2em 0 .4em} h3 small{color:var(--mute);font-weight:normal}
h4{font-size:1em;margin:.9em 0 .3em}
.cards{display:grid;grid-template-columns:repeat(auto-fit,minmax(128px,1fr));gap:8px;
 margin:8px 0}
.card{border:1px solid var(--line);border-radius:6px;padding:6px 10px;background:#fbfbfb}
.card b{display:block;font-size:1.3em} .card span{color:var(--mute);font-size:.85em}
.verdict{border-left:5px solid var(--ok);background:#eef8f0;padding:6px 12px;margin:10px 0}
.verdict.bad{border-color:#d97706;background:#fff7e6}
.verdict ul{margin:4px 0 0 0;padding-left:20px}
.ok{color:var(--ok)} .bad{color:var(--bad)} .note{color:var(--mute);font-size:.88em}
table{border-collapse:collapse;margin:6px 0;font-size:.9em}
th,td{border-bottom:1px solid var(--line);padding:3px 8px;text-align:right;vertical-align:top}
th:first-child,td:first-child{text-align:left}
td.msg{text-align:left;max-width:34em}
.scroll{overflow-x:auto}
figure{margin:0} figcaption{color:var(--mute);font-size:.85em}
img{max-width:100%;height:auto;display:block}
svg.photo{width:100%;height:auto;display:block;background:#ccc}
svg.photo polyline{fill:none;stroke-width:1.8;vector-effect:non-scaling-stroke;
 stroke-linejoin:round}
svg.photo polyline.ol{stroke:#000;stroke-width:3}
svg.photo text.lbl{fill:#000;stroke:#fff;stroke-opacity:.85;paint-order:stroke;
 stroke-width:.28em;font-family:sans-serif;text-anchor:middle;dominant-baseline:central}
svg.cbar{vertical-align:middle;width:260px;max-width:100%;height:auto}
svg.cbar text{font-size:10px;fill:#333}
.profiles{display:grid;grid-template-columns:repeat(auto-fill,minmax(150px,1fr));gap:4px 6px}
svg.prof{width:100%;height:auto;display:block}
svg.prof .frame,svg.chart .frame,svg.rose .frame,svg.bow .frame{fill:none;stroke:#999;
 stroke-width:.8;vector-effect:non-scaling-stroke}
svg.prof .zero{stroke:#aaa;stroke-width:.6}
svg.prof .pr{fill:none;stroke-width:1.6;stroke-linejoin:round}
svg.prof .ph{font-size:10.5px;fill:#222} svg .ax{font-size:11px;fill:#333}
svg.chart{width:100%;max-width:720px;height:auto;display:block}
svg.chart .grid{stroke:#eee;stroke-width:1}
.legend{font-size:.82em;color:var(--mute);display:flex;flex-wrap:wrap;gap:2px 12px}
.legend i{display:inline-block;width:10px;height:10px;border-radius:50%;margin-right:4px;
 vertical-align:middle}
svg.cover{width:100%;max-width:560px;height:auto;display:block;border:1px solid #999}
svg.rose{width:100%;max-width:300px;height:auto;display:block}
svg.rose .spoke{stroke:#0b57d0;stroke-linecap:round}
svg.bow{width:100%;height:auto;display:block;background:#fafafa}
svg.bow .tls{stroke:#bbb;stroke-width:.8;vector-effect:non-scaling-stroke}
svg.bow .bw{fill:none;stroke-width:1.4;vector-effect:non-scaling-stroke}
.narrow{max-width:760px}
svg.field{width:100%;height:auto;display:block}
svg.field .iso{fill:none;stroke:#fff;stroke-opacity:.6;stroke-width:.6;
 vector-effect:non-scaling-stroke}
svg.field .isol{fill:#fff;fill-opacity:.85;text-anchor:middle;font-family:sans-serif}
svg.field .arrow{fill:none;stroke-linecap:round}
.two{display:grid;grid-template-columns:repeat(auto-fit,minmax(300px,1fr));gap:8px 22px}
section.photo{border-top:1px solid var(--line);padding-top:4px;margin-top:14px}
details{margin-top:2em} pre{font-size:.8em;overflow-x:auto}
footer{margin-top:2em;color:var(--mute);font-size:.85em}
@media (max-width:600px){body{font-size:14px} main{padding:6px}
 th,td{padding:2px 4px} .profiles{grid-template-columns:repeat(2,1fr)}}
@media print{
 header{position:static;background:none;border:0} nav{display:none}
 body{font-size:10.5pt} main{max-width:none;padding:0}
 a{color:inherit;text-decoration:none}
 section.photo{break-before:page} section.photo figure,.two>div,svg.prof,table{break-inside:avoid}
 .profiles{grid-template-columns:repeat(6,1fr)}
 details{display:none} .verdict{break-inside:avoid}
 *{-webkit-print-color-adjust:exact;print-color-adjust:exact}
}
"""


def card(label: str, value: str, sub: str = "") -> str:
    return (f'<div class="card"><span>{esc(label)}</span><b>{esc(value)}</b>'
            + (f"<span>{esc(sub)}</span>" if sub else "") + "</div>")


def _f(v: float | None) -> str:
    if v is None or not np.isfinite(v):
        return "n/a"
    return f"{v:.4f}" if abs(v) < 10 else f"{v:.2f}"


def figures_table(rows: Sequence[tuple[str, Sequence[float | None]]], head: str = "") -> str:
    """Rows of (label, [pooled RMS, mean line RMS, d_max, max]) in px."""
    body = "".join(f"<tr><td>{esc(lab)}</td>" + "".join(f"<td>{_f(v)}</td>" for v in vals)
                   + "</tr>" for lab, vals in rows)
    return (f'<div class="scroll"><table class="figs"><thead><tr><th>{esc(head)}</th>'
            '<th>pooled RMS</th><th>mean line RMS</th><th>d_max</th><th>max</th></tr></thead>'
            f"<tbody>{body}</tbody></table></div>")


def diag_table(diags: Sequence[Diagnostic]) -> str:
    """Diagnostics: name, value, threshold, verdict and what to do."""
    rows = []
    for d in diags:
        verdict = ("" if d.ok is None else '<span class="ok">ok</span>' if d.ok
                   else '<span class="bad">warning</span>')
        val = "" if d.value is None else esc(d.value)
        thr = "" if d.threshold is None else esc(d.threshold)
        rows.append(f"<tr><td>{esc(d.name)}</td><td>{val}</td><td>{thr}</td><td>{verdict}</td>"
                    f'<td class="msg">{esc(d.message)}</td></tr>')
    return ('<div class="scroll"><table class="diag"><thead><tr><th>diagnostic</th><th>value'
            '</th><th>threshold</th><th></th><th>meaning</th></tr></thead><tbody>'
            + "".join(rows) + "</tbody></table></div>")
