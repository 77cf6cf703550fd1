"""``report.html``: the load-test report to open in a browser, beside ``report.md``.

The same text, tables and plots as ``report.md`` (converted from it, so the two never
disagree), in the dashboard's style, as one static file: the plots are the PNG files beside it,
and nothing is loaded from anywhere else.
"""

from __future__ import annotations

import html
import re
from pathlib import Path

STYLE = """
:root { --ink: #1d2530; --muted: #5b6673; --line: #d8dee6; --panel: #fff; --page: #f3f5f8;
  --accent: #1f4e79; --good: #2e7d32; --bad: #b3261e;
  font-family: system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif;
  color: var(--ink); background: var(--page); font-size: 14px; }
body { margin: 0; }
header { padding: 10px 24px; background: var(--accent); color: #fff; font-weight: 700; }
main { padding: 16px 24px; max-width: 1200px; }
h1 { font-size: 20px; } h2 { font-size: 16px; margin-top: 24px; }
h1.pass { color: var(--good); } h1.fail { color: var(--bad); }
table { border-collapse: collapse; background: var(--panel); font-variant-numeric: tabular-nums;
  margin: 8px 0; }
th, td { padding: 5px 8px; border: 1px solid var(--line); }
th { color: var(--muted); font-size: 12px; text-align: left; }
td.num, th.num { text-align: right; }
img { max-width: 100%; background: var(--panel); border: 1px solid var(--line);
  border-radius: 6px; }
code { background: #e8ecf1; padding: 0 3px; border-radius: 3px; }
strong.fail { color: var(--bad); }
"""


def inline(text: str) -> str:
    """Markdown's inline marks used by ``report.md``: code, bold, emphasis (escaped first)."""
    escaped = html.escape(text, quote=False)
    escaped = re.sub(r"`([^`]+)`", r"<code>\1</code>", escaped)
    escaped = re.sub(r"\*\*([^*]*FAIL[^*]*)\*\*", r'<strong class="fail">\1</strong>', escaped)
    escaped = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", escaped)
    return re.sub(r"(?<![\w*])\*([^*]+)\*(?![\w*])", r"<em>\1</em>", escaped)


def cells(row: str) -> list[str]:
    return [cell.strip() for cell in row.strip().strip("|").split("|")]


def table(rows: list[str]) -> str:
    header, rule, *body = rows
    aligns = ["num" if cell.endswith(":") else "" for cell in cells(rule)]

    def row(tag: str, values: list[str]) -> str:
        parts = (
            f"<{tag}{f' class={align!r}' if align else ''}>{inline(value)}</{tag}>"
            for value, align in zip(values, aligns, strict=False)
        )
        return "<tr>" + "".join(parts) + "</tr>"

    lines = ["<table>", "<thead>", row("th", cells(header)), "</thead>", "<tbody>"]
    lines += [row("td", cells(line)) for line in body]
    return "\n".join([*lines, "</tbody>", "</table>"])


IMAGE = re.compile(r"^!\[([^\]]*)\]\(([^)\s]+)\)$")


def markdown_to_html(markdown: str) -> str:
    """The blocks ``report.md`` is made of: headings, paragraphs, pipe tables, lists, images."""
    blocks: list[str] = []
    lines = markdown.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if not line.strip():
            i += 1
        elif line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            title = line[level:].strip()
            verdict = ""
            if level == 1:
                verdict = ' class="pass"' if title.endswith("PASS") else ' class="fail"'
            blocks.append(f"<h{level}{verdict}>{inline(title)}</h{level}>")
            i += 1
        elif line.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append(lines[i])
                i += 1
            blocks.append(table(rows))
        elif line.startswith("- "):
            items = []
            while i < len(lines) and lines[i].startswith("- "):
                items.append(f"<li>{inline(lines[i][2:])}</li>")
                i += 1
            blocks.append("<ul>" + "".join(items) + "</ul>")
        elif match := IMAGE.match(line.strip()):
            alt, src = (html.escape(part) for part in match.groups())
            blocks.append(f'<p><img src="{src}" alt="{alt}"></p>')
            i += 1
        else:
            paragraph = []
            while i < len(lines) and lines[i].strip() and not lines[i].startswith(("#", "|", "- ")):
                paragraph.append(lines[i])
                i += 1
            blocks.append(f"<p>{inline(' '.join(paragraph))}</p>")
    return "\n".join(blocks)


def write_html(out: Path) -> Path:
    """``out/report.html`` from ``out/report.md``; its path."""
    body = markdown_to_html((out / "report.md").read_text())
    page = f"""<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>sdm load test report</title>
<style>{STYLE}</style>
</head>
<body>
<header>sdm load test report</header>
<main>
{body}
</main>
</body>
</html>
"""
    path = out / "report.html"
    path.write_text(page)
    return path
