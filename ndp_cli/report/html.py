"""``index.html``: one self-contained page (figures embedded as base64 PNG, inline CSS, no scripts)."""

from __future__ import annotations

import base64
import html
import re
from collections.abc import Sequence
from pathlib import Path

from ndp_cli.report.sections import Section, Table

CSS = """
body { font-family: -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif; margin: 0; color: #222;
       background: #fafafa; }
main { max-width: 1180px; margin: 0 auto; padding: 1rem 1.5rem 3rem; }
h1 { font-size: 1.6rem; border-bottom: 2px solid #1f77b4; padding-bottom: .3rem; }
h2 { font-size: 1.25rem; margin-top: 2rem; color: #1f4e79; }
nav { font-size: .9rem; margin-bottom: 1rem; }
nav a { margin-right: .9rem; color: #1f77b4; text-decoration: none; }
.table-wrap { overflow-x: auto; margin: .6rem 0 1.2rem; }
table { border-collapse: collapse; font-size: .85rem; background: #fff; }
caption { text-align: left; font-weight: 600; padding: .3rem 0; }
th, td { border: 1px solid #ddd; padding: .25rem .5rem; text-align: right; white-space: nowrap; }
th { background: #eef3f8; }
td:first-child, th:first-child, td:nth-child(2) { text-align: left; }
.note { font-size: .8rem; color: #555; margin-top: .2rem; }
figure { margin: 1rem 0; background: #fff; border: 1px solid #e3e3e3; padding: .5rem; }
figure img { max-width: 100%; height: auto; display: block; margin: 0 auto; }
figcaption { font-size: .85rem; color: #444; margin-top: .3rem; }
pre { background: #f0f0f0; padding: .6rem; overflow-x: auto; font-size: .8rem; }
.headline { font-size: 1.05rem; background: #eef6ee; border-left: 4px solid #2ca02c; padding: .5rem .8rem; }
"""


def _anchor(title: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-")


def table_html(table: Table) -> str:
    e = html.escape
    head = "".join(f"<th>{e(c)}</th>" for c in table.columns)
    body = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in row) + "</tr>" for row in table.rows)
    note = f'<div class="note">{e(table.note)}</div>' if table.note else ""
    return (
        f'<div class="table-wrap"><table><caption>{e(table.title)}</caption>'
        f"<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>{note}</div>"
    )


def figure_html(png: Path, caption: str) -> str:
    data = base64.b64encode(png.read_bytes()).decode("ascii")
    e = html.escape
    return (
        f'<figure><img alt="{e(caption)}" src="data:image/png;base64,{data}">'
        f"<figcaption>{e(caption)}</figcaption></figure>"
    )


def render_html(title: str, sections: Sequence[Section], root: Path) -> str:
    """The page; figure paths in ``sections`` are relative to ``root`` and embedded."""
    e = html.escape
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{e(title)}</title><style>{CSS}</style></head><body><main>",
        f"<h1>{e(title)}</h1>",
        "<nav>" + "".join(f'<a href="#{_anchor(s.title)}">{e(s.title)}</a>' for s in sections) + "</nav>",
    ]
    for i, sec in enumerate(sections):
        parts.append(f'<section id="{_anchor(sec.title)}"><h2>{e(sec.title)}</h2>')
        for j, p in enumerate(sec.paragraphs):
            cls = ' class="headline"' if i == 0 and j == 0 else ""
            parts.append(f"<p{cls}>{e(p)}</p>")
        parts += [table_html(t) for t in sec.tables]
        parts += [figure_html(root / f.path, f.caption) for f in sec.figures]
        if sec.preformatted:
            parts.append(f"<pre>{e(sec.preformatted)}</pre>")
        parts.append("</section>")
    parts.append("</main></body></html>")
    return "\n".join(parts) + "\n"
