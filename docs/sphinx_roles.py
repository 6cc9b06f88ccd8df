"""MkDocs hook: show the docstrings' Sphinx roles (:class:`~a.b.C`, :func:`f`, ...) as plain code.

The docstrings are written for Sphinx-style readers; mkdocstrings renders them as Markdown, where a role
would stay as literal text (":class:" followed by code). ``~`` keeps the last dotted name, as in Sphinx.
"""

from __future__ import annotations

import re

ROLE = re.compile(r":(?:py:)?(?:class|func|meth|attr|data|mod|exc|obj|const):<code>(~?)([^<]*)</code>")


def _code(match: re.Match[str]) -> str:
    short, name = match.group(1), match.group(2)
    return f"<code>{name.rsplit('.', 1)[-1] if short else name}</code>"


def on_page_content(html: str, **kwargs) -> str:
    return ROLE.sub(_code, html)
