"""``report.md``: the report's sections as Markdown, tables as pipe tables, figures linked as PNG files."""

from __future__ import annotations

from collections.abc import Sequence

from ndp_cli.report.sections import Section, Table


def _escape(cell: str) -> str:
    return cell.replace("|", "\\|").replace("\n", " ")


def table_markdown(table: Table) -> str:
    lines = [f"**{table.title}**", ""]
    lines.append("| " + " | ".join(_escape(c) for c in table.columns) + " |")
    lines.append("|" + "|".join("---" for _ in table.columns) + "|")
    for row in table.rows:
        lines.append("| " + " | ".join(_escape(c) for c in row) + " |")
    if table.note:
        lines += ["", f"_{table.note}_"]
    return "\n".join(lines)


def render_markdown(title: str, sections: Sequence[Section]) -> str:
    out = [f"# {title}", ""]
    for sec in sections:
        out += [f"## {sec.title}", ""]
        for p in sec.paragraphs:
            out += [p, ""]
        for t in sec.tables:
            out += [table_markdown(t), ""]
        for f in sec.figures:
            out += [f"![{f.caption}]({f.path.as_posix()})", "", f"_{f.caption}_", ""]
        if sec.preformatted:
            out += ["```text", sec.preformatted.rstrip(), "```", ""]
    return "\n".join(out).rstrip() + "\n"
