"""``trinav report``'s HTML page: one self-contained file that opens in any browser.

The same table and notes as report.md, the figures embedded (PNG as data: URIs, SVG inline),
the configuration file's text and the command that made the report, so the page can be
mailed or copied off the ship on its own.
"""

from __future__ import annotations

import base64
import html
import re
from collections.abc import Sequence
from pathlib import Path

from trinav.config import Config
from trinav.core.records import CHANNELS
from trinav.tools.report.voyage import (
    COLUMNS,
    NAMES,
    SUMMARY_ROWS,
    Dropped,
    Figures,
    Row,
    Ticks,
    cells,
    column_heads,
    dropped_note,
    exceeded_expectation,
    header_lines,
    section_rows,
    weighting_note,
)

STYLE = """
body { font-family: sans-serif; margin: 1.5em auto; max-width: 1100px; color: #111; }
table { border-collapse: collapse; margin: 0.5em 0 1em; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 0.2em 0.55em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
tr.summary td { font-weight: bold; background: #eef; }
img, svg { max-width: 100%; height: auto; display: block; margin: 0.4em 0; }
pre { background: #f4f4f4; padding: 0.6em; overflow-x: auto; font-size: 0.85em; }
h2 { border-bottom: 1px solid #ccc; margin-top: 1.6em; }
p.note { max-width: 60em; }
"""


def _inline(text: str) -> str:
    """The notes' Markdown `code` and *emphasis* as HTML, the rest escaped."""
    parts = html.escape(text, quote=False).split("`")
    out = [f"<code>{p}</code>" if i % 2 else re.sub(r"\*([^*\s][^*]*)\*", r"<em>\1</em>", p)
           for i, p in enumerate(parts)]  # fmt: skip
    return "".join(out)


def _figure(out: Path, name: str, alt: str) -> str:
    path = out / name
    if name.endswith(".svg"):
        svg = path.read_text(encoding="utf-8")
        svg = svg[svg.index("<svg") :]  # the XML declaration and doctype do not belong inline
        return f'<figure role="img" aria-label="{html.escape(alt)}">{svg}</figure>'
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _table(rows: Sequence[Row], channel: str) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in column_heads(channel))
    body = []
    for r in rows:
        cls = ' class="summary"' if r.period in SUMMARY_ROWS else ""
        body.append(f"<tr{cls}>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells(r, channel)) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def page(
    rows: Sequence[Row],
    ticks: Ticks,
    config: Config,
    logs: Sequence[str],
    reference: str | None,
    made: dict[tuple[str, str], Figures],
    dropped: Sequence[Dropped],
    out: Path,
    command: str,
) -> str:
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        "<title>trinav report</title>",
        f"<style>{STYLE}</style></head><body>",
        "<h1>trinav report</h1>",
    ]
    facts = header_lines(ticks, config, logs, reference)
    parts.append("<ul>" + "".join(f"<li>{_inline(line)}</li>" for line in facts) + "</ul>")
    if command:
        parts.append(f"<p>Made by:</p><pre>{html.escape(command)}</pre>")
    try:
        text = Path(config.path).read_text(encoding="utf-8") if config.path else ""
    except OSError:
        text = ""
    if text:
        where = html.escape(str(config.path))
        parts.append(f"<details><summary>The configuration, <code>{where}</code></summary>")
        parts.append(f"<pre>{html.escape(text)}</pre></details>")
    notes = [COLUMNS, exceeded_expectation(config), weighting_note(config), dropped_note(dropped, config)]
    parts += [f'<p class="note">{_inline(n)}</p>' for n in notes if n]
    for name in ticks.names:
        for channel in CHANNELS:
            anchor = re.sub(r"[^A-Za-z0-9_-]", "_", f"{name}_{channel}")
            parts.append(f'<h2 id="{anchor}">{html.escape(name)}, {NAMES[channel]}</h2>')
            parts.append(_table(section_rows(rows, name, channel), channel))
            fig = made.get((name, channel))
            if fig is None:
                continue
            parts.append(_figure(out, fig.voyage, f"{name} {channel}: Figure 1 of the voyage"))
            parts.append(_figure(out, fig.indices, f"{name} {channel}: RMSE estimate and limiting error"))
            if fig.days:
                parts.append(f"<details><summary>Figure 1 by day ({len(fig.days)})</summary>")
                for day, file in fig.days:
                    parts.append(_figure(out, file, f"{name} {channel}: Figure 1 of {day}"))
                parts.append("</details>")
    parts.append('<p>Machine-readable: <a href="table.csv">table.csv</a> (beside this file).</p>')
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
