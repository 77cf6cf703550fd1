"""A Griffe extension that reads sdm's docstrings as they are written: Google-style sections with
a few reStructuredText habits, which Markdown would otherwise render wrongly.

- Sphinx roles, ``:class:`~sdm_core.learner.Decision```, become code spans (``Decision``: a
  leading ``~`` keeps the last name only).
- Doctest paragraphs outside a section (``>>>`` lines and their output, up to a blank line) become
  ``pycon`` code blocks, instead of nested block quotes.
- Literal blocks, a paragraph ending in ``::`` and the indented lines after it, become code
  blocks, the ``::`` a ``:``.
- An ``Example:`` section is an ``Examples:`` section (Griffe's name for it), so its doctests
  are code too.

mkdocs.yml loads it (``extensions: [docs/_ext/rst_docstrings.py]``); the docstrings themselves
stay plain text for ``help()`` and the doctests.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:py:)?(?:mod|class|func|meth|attr|data|exc|obj|const):`(~?)([^`]+)`")


def role_to_code(match: re.Match[str]) -> str:
    short, target = match.groups()
    return f"`{target.rsplit('.', 1)[-1] if short else target}`"


def indentation(line: str) -> int:
    return len(line) - len(line.lstrip())


def convert(text: str) -> str:
    """The docstring ``text`` with roles, doctest paragraphs and literal blocks in Markdown."""
    lines = ROLE.sub(role_to_code, text).splitlines()
    out: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.strip() == "Example:":
            line = line.replace("Example:", "Examples:")
        if line.startswith(">>>"):  # a doctest paragraph, at the docstring's own margin
            out += ["```pycon"]
            while i < len(lines) and lines[i].strip():
                out.append(lines[i])
                i += 1
            out += ["```"]
            continue
        if line.rstrip().endswith("::") and not line.lstrip().startswith(">>>"):
            margin = indentation(line)
            head = line.rstrip()[:-2].rstrip()
            j = i + 1
            while j < len(lines) and not lines[j].strip():
                j += 1
            block: list[str] = []
            while j < len(lines) and (not lines[j].strip() or indentation(lines[j]) > margin):
                block.append(lines[j])
                j += 1
            while block and not block[-1].strip():
                block.pop()
            if block:
                inner = min(indentation(b) for b in block if b.strip())
                pad = " " * margin
                if head.strip():
                    out += [head + ":", ""]
                out += [pad + "```text", *(pad + b[inner:] for b in block), pad + "```", ""]
                i = j
                continue
        out.append(line)
        i += 1
    return "\n".join(out)


class RstDocstrings(griffe.Extension):
    """Converts every docstring as it is loaded (before its sections are parsed)."""

    def on_instance(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = convert(obj.docstring.value)
