"""The page's style sheet and its small HTML pieces (tables, cards)."""

from __future__ import annotations

import string
from collections.abc import Sequence
from typing import Any

from ..numbers import table
from .analysis import Diagnostic
from .figures import esc

CSS = """
:root{--fg:#1a1a1a;--mute:#555;--line:#ddd;--ok:#1a7f37;--bad:#b42318;--bg:#fff;
 --fit:#0b57d0;--held:#9a3412}
*{box-sizing:border-box}
body{margin:0;color:var(--fg);background:var(--bg);
 font:15px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,"Helvetica Neue",Arial,sans-serif}
header{position:sticky;top:0;z-index:2;background:#f6f8fa;border-bottom:1px solid var(--line);
 padding:6px 14px;display:flex;flex-wrap:wrap;align-items:baseline;gap:4px 18px}
header h1{font-size:1.15em;margin:0}
nav a{margin-right:12px;color:#0b57d0;text-decoration:none}
main{max-width:1180px;margin:0 auto;padding:8px 14px 40px;overflow-wrap:anywhere}
h2{font-size:1.3em;border-bottom:2px solid var(--line);padding-bottom:2px;margin-top:1.6em}
h3{font-size:1.08em;margin:1.2em 0 .4em} h3 small{color:var(--mute);font-weight:normal}
h4{font-size:1em;margin:.6em 0 .3em}
.cards{display:grid;grid-template-columns:repeat(auto-fit,minmax(150px,1fr));gap:8px;
 margin:8px 0}
.card{border:1px solid var(--line);border-radius:6px;padding:6px 10px;background:#fbfbfb;
 min-width:0}
.card b{display:block;font-size:1.3em} .card span{color:var(--mute);font-size:.85em;
 display:block}
.card.fit{border-color:#9db8f5} .card.held{border-color:#f0b48a}
.verdict{border-left:5px solid var(--ok);background:#eef8f0;padding:6px 12px;margin:10px 0}
.verdict.warn{border-color:#d97706;background:#fff7e6}
.verdict h3{margin:.2em 0}
.verdict ul{margin:2px 0 4px 0;padding-left:20px}
.verdict>ul>li{margin:3px 0}
.verdict ul.items{padding-left:16px}
.verdict li.vi details{display:inline}
.verdict li.vi summary{cursor:pointer}
.verdict details ul{font-size:.9em;color:var(--mute)}
.verdict .quiet{color:var(--mute);font-size:.9em}
.ok{color:var(--ok)} .bad{color:var(--bad)} .note{color:var(--mute);font-size:.88em}
.role{display:inline-block;font-size:.78em;font-weight:600;border-radius:4px;padding:0 5px;
 margin-left:6px;vertical-align:middle;border:1px solid currentColor;white-space:nowrap}
.role.fit{color:var(--fit);background:#eef3fe} .role.held{color:var(--held);background:#fdf3ec}
table{border-collapse:collapse;margin:6px 0;font-size:.9em;max-width:100%}
th,td{border-bottom:1px solid var(--line);padding:3px 8px;text-align:right;vertical-align:top}
th{overflow-wrap:normal}
th:first-child,td:first-child{text-align:left}
td{white-space:nowrap} td:first-child,table.diag td,td[colspan]{white-space:normal}
table.diag td:first-child{overflow-wrap:anywhere}
tr.fit td:first-child{border-left:3px solid var(--fit)}
tr.held td:first-child{border-left:3px solid var(--held)}
table.diag{width:100%} table.diag caption{display:none}
table.diag td.nm{text-align:left}
table.diag td.st{white-space:nowrap}
table.diag tr.msg td{text-align:left;color:var(--mute);font-size:.92em;padding-top:0;
 border-bottom:1px solid var(--line)}
table.diag tr:has(+tr.msg) td{border-bottom:0}
.tip{text-decoration:underline dotted #999;text-underline-offset:2px;cursor:help}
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
.two>div{min-width:0}
.pgrid{display:grid;grid-template-columns:minmax(0,11fr) minmax(0,9fr);gap:8px 20px;
 align-items:start}
.pgrid>div{min-width:0}
section.photo{border-top:1px solid var(--line);padding-top:4px;margin-top:14px}
section.photo>details,section#summary>details{margin:.4em 0}
section.photo>details>summary,section#summary>details>summary{cursor:pointer;font-weight:600}
details.params{margin-top:2em} pre{font-size:.8em;overflow-x:auto}
footer{margin-top:2em;color:var(--mute);font-size:.85em}
@media (max-width:900px){.pgrid{grid-template-columns:minmax(0,1fr)}}
@media (max-width:600px){body{font-size:14px} main{padding:6px}
 th,td{padding:2px 4px} .profiles{grid-template-columns:repeat(2,minmax(0,1fr))}
 .cards{grid-template-columns:repeat(2,minmax(0,1fr))}
 table.rf,table.rf tbody,table.rf tr,table.rf td{display:block;width:100%}
 table.rf thead{display:none}
 table.diag caption{display:block;text-align:left;font-weight:600;margin-top:.6em}
 table.rf tr{border-bottom:1px solid var(--line);padding:3px 0}
 table.rf td{border:0;text-align:left;padding:0 4px}
 table.rf td[data-label]{display:inline-block;width:auto;margin-right:10px}
 table.rf td[data-label]::before{content:attr(data-label) ": ";color:var(--mute)}
 table.rf td:empty{display:none}
 table.diag tr.msg{border-bottom:1px solid var(--line)}
 table.diag tr:has(+tr.msg){border-bottom:0}
 table.figs{font-size:.82em} table.figs th,table.figs td{padding:2px 3px}
 svg.photo text.lbl{transform-box:fill-box;transform-origin:center;transform:scale(2)}}
@media print{
 header{position:static;background:none;border:0} nav{display:none}
 body{font-size:10.5pt} main{max-width:none;padding:0}
 a{color:inherit;text-decoration:none}
 section.photo{break-before:page} section.photo figure,.two>div,svg.prof,table{break-inside:avoid}
 .profiles{grid-template-columns:repeat(6,1fr)}
 details.params{display:none} .verdict{break-inside:avoid}
 *{-webkit-print-color-adjust:exact;print-color-adjust:exact}
}
"""


#: The page: one self-contained HTML document, filled by :func:`calharp.report._page`
#: (``$name`` the parts; each part is HTML already escaped where it holds text).
PAGE = string.Template(
    '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
    '<meta name="viewport" content="width=device-width, initial-scale=1">'
    '<title>$title</title><style>$css</style></head><body>'
    '<header><h1>$title</h1>$nav</header><main>'
    '<section id="summary"><h2>Summary</h2><div class="cards">$cards</div>'
    '$verdict$figures'
    '<table class="photos rf"><thead><tr><th>photo</th>$role_head'
    '<th>strings</th><th>lines</th><th>pooled RMS</th><th>mean line RMS</th><th>d_max</th>'
    '$after_head<th>verdict</th></tr></thead><tbody>$table_rows</tbody>'
    '</table><p class="note">Figures in px. Line RMS: RMS distance of a line\'s '
    'smoothed edge points to their total-least-squares line (the seed\'s S); d_max: RMS over '
    'lines of their peak-to-peak residual; pooled: over all points of all lines.'
    '$table_notes</p></section>'
    '<section id="photos"><h2>Photos</h2>$photos</section>'
    '$set$model'
    '<details class="params"><summary>Measurement parameters</summary><pre>'
    '$params</pre></details>'
    '<footer>calharp $version, <time datetime="$stamp">$stamp</time>. '
    'Coordinates: (0, 0) is the centre of the top-left pixel, x to the right, y down.'
    '</footer></main>'
    '</body></html>\n')


def card(label: str, value: str, sub: str = "", cls: str = "") -> str:
    return (f'<div class="card{" " + cls if cls else ""}"><span>{esc(label)}</span>'
            f'<b>{esc(value)}</b>' + (f"<span>{esc(sub)}</span>" if sub else "") + "</div>")


_f = table  # a figure of a table (calharp.numbers)


def figures_table(rows: Sequence[tuple[Any, ...]], head: str = "") -> str:
    """Rows of (label, [pooled RMS, mean line RMS, d_max, max, shape, noise]) in px, or
    (label, values, class): ``fit`` or ``held`` marks the fitted and the held-out photos' rows.
    Shape and noise: the noise-separated figures (docs/method.md, 6b), n/a without strings."""
    body = []
    for row in rows:
        lab, vals = row[0], row[1]
        cls = f' class="{row[2]}"' if len(row) > 2 and row[2] else ""
        body.append(f"<tr{cls}><td>{esc(lab)}</td>" + "".join(f"<td>{_f(v)}</td>" for v in vals)
                    + "</tr>")
    return (f'<table class="figs"><thead><tr><th>{esc(head)}</th>'
            '<th>pooled RMS</th><th>mean line RMS</th><th>d_max</th><th>max</th>'
            '<th title="the strings\' straightness with the photo\'s noise taken out">shape</th>'
            '<th title="the noise of one edge">noise</th></tr></thead>'
            f'<tbody>{"".join(body)}</tbody></table>')


def diag_table(diags: Sequence[Diagnostic], head: Sequence[str] = ("figure", "value")) -> str:
    """Diagnostics: a plain name (its meaning as the tooltip), value, threshold, status; a
    warning's text on a row of its own beneath. `head` names the first two columns."""
    rows = []
    for d in diags:
        if d.ok is None:
            status, cls = ("\u2013", "")
        elif d.ok:
            status, cls = ("ok", "ok")
        else:
            status, cls = (d.message if d.message and len(d.message) <= 24 else "warning",
                           "bad")
        val = "" if d.value is None else esc(d.value)
        thr = "" if d.threshold in (None, "") else esc(d.threshold)
        tip = f' title="{esc(d.meaning)}"' if d.meaning else ""
        name = (f'<span class="tip"{tip}>{esc(d.name)}</span>' if d.meaning else esc(d.name))
        rows.append(f'<tr><td class="nm">{name}</td>'
                    f'<td data-label="{esc(head[1])}">{val}</td>'
                    f'<td data-label="threshold">{thr}</td>'
                    f'<td data-label="status" class="st {cls}">{esc(status)}</td></tr>')
        if d.message and (d.ok is not False or len(d.message) > 24):
            rows.append(f'<tr class="msg"><td colspan="4">{esc(d.message)}</td></tr>')
    # the table's name, for the phone where the head row is hidden
    cap = f'<caption>{esc(head[0])}</caption>' if head[0] != "figure" else ""
    return (f'<table class="diag rf">{cap}<thead><tr><th>{esc(head[0])}</th>'
            f'<th>{esc(head[1])}</th>'
            '<th>threshold</th><th>status</th></tr></thead><tbody>' + "".join(rows)
            + "</tbody></table>")
