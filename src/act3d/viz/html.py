"""Self-contained HTML pages: plotly.js is inlined (about 4.6 MB), nothing is fetched from a
network, so a page works offline and can be mailed or attached to an issue."""

from __future__ import annotations

import html
from pathlib import Path

import plotly.graph_objects as go
from plotly.offline import get_plotlyjs

PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{title}</title>
<style>
body {{ font-family: sans-serif; margin: 8px 16px; }}
h1 {{ font-size: 1.2em; margin: 4px 0; }}
.notes {{ color: #444; font-size: 0.9em; margin: 2px 0 6px 0; }}
</style>
<script type="text/javascript">{plotlyjs}</script>
</head>
<body>
<h1>{heading}</h1>
{notes}
{figure}
{extra}
</body>
</html>
"""


def write_page(path: str | Path, figure: go.Figure, heading: str, notes: list[str] = (), extra_html: str = "") -> Path:
    """Write ``figure`` as a standalone page at ``path`` (parent folders created).

    heading and notes are plain text (escaped); extra_html is inserted verbatim after the figure.
    Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    div = figure.to_html(full_html=False, include_plotlyjs=False, div_id="figure", default_height="80vh",
                         config={"displaylogo": False, "responsive": True})
    page = PAGE.format(
        title=html.escape(heading),
        plotlyjs=get_plotlyjs(),
        heading=html.escape(heading),
        notes="\n".join(f'<p class="notes">{html.escape(n)}</p>' for n in notes),
        figure=div,
        extra=extra_html,
    )
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(page, encoding="utf-8")
    tmp.replace(path)
    return path
