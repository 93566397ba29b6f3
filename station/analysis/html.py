"""Self-contained HTML pieces: every figure embedded as a base64 PNG, no outside requests.

All text is escaped here; callers pass plain strings and rows (dicts).
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from station.analysis.checks import HOLDS, NOT_SHOWN, Check

_CSS = """
body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
h1{margin-bottom:.2em} h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;margin:.6em 0 1.2em;font-size:.85em}
th,td{border:1px solid #bbb;padding:.2em .5em;text-align:right}
th{background:#e8e8e8} td:first-child,th:first-child{text-align:left}
caption{caption-side:top;text-align:left;font-weight:600;padding:.3em 0}
figure{margin:1em 0} figure img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:.85em;color:#444;margin-top:.3em}
.synthetic{background:#a00000;color:#fff;padding:.5em 1em;font-weight:700;letter-spacing:.05em}
.holds{color:#096b0f;font-weight:700} .notshown{color:#2f4a6b;font-weight:700}
.unknown{color:#8a6d00;font-weight:700} .mismatch{background:#ffe0e0}
.notes li{color:#7a4b00} code{background:#f3f3f3;padding:0 .2em}
"""


def count(n: int, noun: str, plural: str | None = None) -> str:
    """``1 session`` / ``4 sessions``."""
    return f"{n} {noun if n == 1 else (plural or noun + 's')}"


def esc(text: object) -> str:
    return html.escape(str(text), quote=True)


def fmt(value: object, digits: int = 3) -> str:
    """A table cell: floats with ``digits`` decimals, ``-`` for missing values."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def page(title: str, parts: Sequence[str], synthetic: str = "") -> str:
    banner = f'<p class="synthetic">{esc(synthetic)}</p>' if synthetic else ""
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{esc(title)}</title><style>{_CSS}</style></head><body>"
            f"{banner}<h1>{esc(title)}</h1>" + "\n".join(parts) + "</body></html>\n")


def heading(text: str) -> str:
    return f"<h2>{esc(text)}</h2>"


def para(text: str) -> str:
    return f"<p>{esc(text)}</p>"


def bullets(items: Sequence[str], css: str = "") -> str:
    cls = f' class="{css}"' if css else ""
    return f"<ul{cls}>" + "".join(f"<li>{esc(i)}</li>" for i in items) + "</ul>"


def figure(path: Path, caption: str) -> str:
    """The PNG at ``path`` embedded as a data URI, with its caption."""
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return (f'<figure><img alt="{esc(Path(path).name)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{esc(caption)} (<code>{esc(Path(path).name)}</code>)</figcaption></figure>")


def table(rows: Sequence[Mapping], caption: str, csv_name: str | None = None,
          columns: Sequence[str] | None = None, highlight: str | None = None,
          digits: int = 3) -> str:
    """A table of ``rows`` (dicts); rows whose ``highlight`` column is non-empty are marked."""
    if not rows:
        return f"<p><em>{esc(caption)}: no rows.</em></p>"
    cols = list(columns or rows[0].keys())
    src = f" (<code>{esc(csv_name)}</code>)" if csv_name else ""
    head = "".join(f"<th>{esc(c)}</th>" for c in cols)
    body = []
    for r in rows:
        cls = ' class="mismatch"' if highlight and r.get(highlight) else ""
        body.append(f"<tr{cls}>" + "".join(f"<td>{esc(fmt(r.get(c), digits))}</td>" for c in cols)
                    + "</tr>")
    return (f"<table><caption>{esc(caption)}{src}</caption><tr>{head}</tr>"
            + "".join(body) + "</table>")


def _number(x: float | None) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    return f"{x:.3g}" if abs(x) < 1000 else f"{x:.0f}"


def inference(c: Check) -> str:
    """'estimate 0.42 (95 % CI 0.21 to 0.63), p = 0.003, n = 8: paired t-test ...' (plain
    text; empty for a check that was not tested)."""
    if c.p_value is None:
        return ""
    holm = "" if c.p_holm is None else f" (Holm over the checks: {c.p_holm:.3g})"
    return (f"{c.estimate_of}: {_number(c.estimate)} (95 % CI {_number(c.ci95_low)} to "
            f"{_number(c.ci95_high)}); one-sided p = {c.p_value:.3g}{holm}, n = {c.n}; "
            f"{c.test}")


def checks(items: Sequence[Check]) -> str:
    """The directional findings with their verdicts, estimates, intervals and p."""
    out = []
    for c in items:
        # not shown is not refuted: its own colour, not the red of a failure
        css = "holds" if c.status == HOLDS else "notshown" if c.status == NOT_SHOWN else "unknown"
        stat = inference(c)
        stat = f"<br><small><b>{esc(stat)}</b></small>" if stat else ""
        detail = f"<br><small>{esc(c.detail)}</small>" if c.detail else ""
        out.append(f'<li>({esc(c.key)}) {esc(c.claim)}: <span class="{css}">{esc(c.verdict)}'
                   f"</span>{stat}{detail}</li>")
    return "<ul>" + "".join(out) + "</ul>"
