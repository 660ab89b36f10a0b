"""Blocks of text, tables, code and images, written both as Markdown and as a self-contained HTML page.

A :class:`Document` is a list of blocks; :meth:`Document.markdown` writes them
as Markdown that links its images, :meth:`Document.html` as one HTML page that
embeds them as base64 data URIs.  Text that stored data puts in a block (a
label, an env kwarg) cannot open raw HTML in either form nor leave its block,
and each HTML table sits in a box that scrolls sideways when it is wider than
the page, so the page itself never does.  The evaluation report
(:mod:`mobman.eval.report`) and the paper's Section V example
(:mod:`mobman.eval.reproduce`) are written with it.
"""

from __future__ import annotations

import base64
import html
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any


class Document:
    """Blocks rendered both as Markdown and as HTML."""

    def __init__(self) -> None:
        self.blocks: list[tuple[str, Any]] = []

    def heading(self, text: str, level: int = 2) -> None:
        self.blocks.append(("heading", (level, text)))

    def paragraph(self, text: str) -> None:
        self.blocks.append(("paragraph", text))

    def table(self, header: Sequence[str], rows: Sequence[Sequence[str]], caption: str | None = None) -> None:
        """A table with an optional caption (a bold line above it in Markdown, ``<caption>`` in HTML)."""
        self.blocks.append(("table", (list(header), [list(r) for r in rows], caption)))

    def image(self, path: Path, caption: str, mime: str = "image/png") -> None:
        self.blocks.append(("image", (path, caption, mime)))

    def code(self, text: str) -> None:
        self.blocks.append(("code", text))

    def markdown(self, base: Path) -> str:
        """The document as Markdown; text that stored data put in it cannot open raw HTML or leave its block."""
        out: list[str] = []
        for kind, value in self.blocks:
            if kind == "heading":
                out.append("#" * value[0] + " " + _markdown_text(value[1]))
            elif kind == "paragraph":
                out.append(_markdown_text(value))
            elif kind == "code":
                longest = max((len(run) for run in re.findall(r"`+", value)), default=0)
                fence = "`" * max(3, longest + 1)
                out.append(f"{fence}\n{value}\n{fence}")
            elif kind == "table":
                header, rows, caption = value
                if caption:
                    out.append(f"**{_markdown_text(caption)}**\n")
                out.append("| " + " | ".join(_markdown_cell(h) for h in header) + " |")
                out.append("| " + " | ".join("---" for _ in header) + " |")
                out.extend("| " + " | ".join(_markdown_cell(c) for c in row) + " |" for row in rows)
            else:
                path, caption, _ = value
                caption = _markdown_text(caption)
                out.append(f"![{caption}]({os.path.relpath(path, base).replace(os.sep, '/')})\n\n*{caption}*")
            out.append("")
        return "\n".join(out)

    def html(self, title: str) -> str:
        out = [
            "<!DOCTYPE html>",
            '<html lang="en"><head><meta charset="utf-8">',
            f"<title>{html.escape(title)}</title>",
            f"<style>{_STYLE}</style></head><body>",
        ]
        for kind, value in self.blocks:
            if kind == "heading":
                out.append(f"<h{value[0]}>{html.escape(value[1])}</h{value[0]}>")
            elif kind == "paragraph":
                out.append(f"<p>{_inline_html(value)}</p>")
            elif kind == "code":
                out.append(f"<pre>{html.escape(value)}</pre>")
            elif kind == "table":
                header, rows, caption = value
                out.append(f'<div class="{TABLE_BOX_CLASS}"><table>')
                if caption:
                    out.append(f"<caption>{_inline_html(caption)}</caption>")
                out.append("<tr>" + "".join(f"<th>{_inline_html(h)}</th>" for h in header) + "</tr>")
                out.extend("<tr>" + "".join(f"<td>{_inline_html(c)}</td>" for c in row) + "</tr>" for row in rows)
                out.append("</table></div>")
            else:
                path, caption, mime = value
                data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
                out.append(
                    f'<figure><img src="data:{mime};base64,{data}" alt="{html.escape(caption)}">'
                    f"<figcaption>{html.escape(caption)}</figcaption></figure>"
                )
        out.append("</body></html>")
        return "\n".join(out)


#: Class of the box around each HTML table: it scrolls sideways when the table is wider than the page.
TABLE_BOX_CLASS = "table-box"
#: Style sheet of ``report.html``: the body is at most 1200 px wide, long words and inline code break rather
#: than widen the page, and a table wider than the body scrolls inside its own box.
_STYLE = (
    "body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222;"
    "overflow-wrap:break-word}"
    f".{TABLE_BOX_CLASS}{{overflow-x:auto;max-width:100%;margin:1em 0}}"
    "table{border-collapse:collapse;font-size:0.85em}"
    "caption{text-align:left;font-weight:bold;padding:0 0 0.3em}"
    "th,td{border:1px solid #ccc;padding:3px 6px;text-align:right;white-space:nowrap}"
    "th{background:#f0f0f0;white-space:normal;min-width:6em;vertical-align:bottom}"
    "td:first-child,th:first-child{text-align:left}img{max-width:100%;height:auto}"
    "p code{overflow-wrap:anywhere}"
    "figure{margin:1em 0}figcaption{font-style:italic;color:#555}pre{background:#f6f6f6;padding:0.6em;"
    "overflow-x:auto;font-size:0.8em}"
)


def _markdown_text(text: str) -> str:
    """Text for one Markdown block: on one line, and no ``<`` that could open raw HTML (``<tag``, ``</``, ``<!``).

    Labels and kwargs come from a results folder; a renderer that passes raw
    HTML through must not meet a ``<script>`` there.  ``<`` before a space
    (``d < ε``) cannot open a tag and stays as it is.
    """
    return re.sub(r"<(?=[A-Za-z/!?])", "&lt;", text.replace("\r", " ").replace("\n", " "))


def _markdown_cell(text: str) -> str:
    """A Markdown table cell: :func:`_markdown_text` with ``|`` escaped (``||J†||`` would split the cell)."""
    return _markdown_text(text).replace("|", "\\|")


def _inline_html(text: str) -> str:
    escaped = html.escape(text)
    parts = escaped.split("`")
    return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))
