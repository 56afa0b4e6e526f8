"""A griffe extension for the docs site (mkdocs.yml loads it): shows the code's
reStructuredText-flavoured docstrings legibly in Markdown.

- a simple table (rows between ``=====  ===`` rules) becomes a fenced text block, so its
  columns keep their alignment instead of collapsing into one paragraph;
- a role such as ``:class:`~carshare_env.envs.CarShareParallelEnv``` becomes inline code.

Only the rendered pages change; the docstrings in the code stay as they are.
"""

from __future__ import annotations

import re
from typing import Any

from griffe import Extension, Object

RULE = re.compile(r"^\s*=+(\s+=+)+\s*$")
ROLE = re.compile(r":(?:py:)?[a-z]+:`~?([^`]+)`")


def fence_tables(text: str) -> str:
    """Wrap every RST simple table (top rule, header rule, bottom rule) in a text fence."""
    lines = text.split("\n")
    out: list[str] = []
    i = 0
    while i < len(lines):
        if not RULE.match(lines[i]):
            out.append(lines[i])
            i += 1
            continue
        rules = [j for j in range(i, len(lines)) if RULE.match(lines[j])][:3]
        end = rules[-1] if len(rules) == 3 else i
        out += ["```text", *lines[i : end + 1], "```"]
        i = end + 1
    return "\n".join(out)


def markdown_docstring(text: str) -> str:
    return ROLE.sub(r"`\1`", fence_tables(text))


class RstDocstrings(Extension):
    def on_object(self, *, obj: Object, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = markdown_docstring(obj.docstring.value)
