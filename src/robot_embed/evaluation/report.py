"""A report: ``report.json`` (every number), ``report.md`` and ``report.html``.

Both documents are rendered from one list of blocks, so they always say the same thing;
the figures are PNG files beside them.
"""

from __future__ import annotations

import html
from collections.abc import Callable
from pathlib import Path
from typing import Any

from robot_embed.io import atomic_write_bytes, atomic_write_json

Block = tuple[Any, ...]


def to_markdown(items: list[Block]) -> str:
    lines: list[str] = []
    for item in items:
        kind = item[0]
        if kind in {"h1", "h2", "h3"}:
            lines += ["#" * int(kind[1]) + " " + item[1], ""]
        elif kind == "p":
            lines += [item[1], ""]
        elif kind == "img":
            lines += [f"![{item[1]}]({item[1]})", "", f"*{item[2]}*", ""]
        elif kind == "table":
            headers, rows = item[1], item[2]
            lines.append("| " + " | ".join(headers) + " |")
            lines.append("|" + "---|" * len(headers))
            lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
            lines.append("")
    return "\n".join(lines)


def to_html(items: list[Block]) -> str:
    body: list[str] = []
    for item in items:
        kind = item[0]
        if kind in {"h1", "h2", "h3"}:
            body.append(f"<{kind}>{html.escape(item[1])}</{kind}>")
        elif kind == "p":
            body.append(f"<p>{html.escape(item[1])}</p>")
        elif kind == "img":
            body.append(
                f'<figure><img src="{html.escape(item[1])}" alt="{html.escape(item[1])}">'
                f"<figcaption>{html.escape(item[2])}</figcaption></figure>"
            )
        elif kind == "table":
            head = "".join(f"<th>{html.escape(h)}</th>" for h in item[1])
            rows = "".join(
                "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>"
                for row in item[2]
            )
            body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto;line-height:1.4}"
        "img{max-width:100%}table{border-collapse:collapse;margin:1em 0}"
        "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}"
        "figcaption{font-style:italic}"
    )
    return (
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>robot-embed report</title>"
        f"<style>{style}</style></head><body>{''.join(body)}</body></html>\n"
    )


def write_report(out: Path, report: dict, build: Callable[[dict], list[Block]]) -> None:
    """``report.json``, and the Markdown and HTML of the blocks ``build`` makes of it."""
    atomic_write_json(out / "report.json", report)
    items = build(report)
    atomic_write_bytes(out / "report.md", to_markdown(items).encode())
    atomic_write_bytes(out / "report.html", to_html(items).encode())
