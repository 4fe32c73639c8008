"""Griffe extension: read the package's Sphinx-flavoured Google docstrings as mkdocstrings renders them.

Two spellings of the docstrings that Sphinx (napoleon) and ruff's pydocstyle read, and griffe's Google parser
does not:

* ``Example:`` sections (as Gymnasium writes them): griffe knows only ``Examples:`` and renders ``Example:`` as an
  admonition of Markdown text, where ``>>>`` lines become nested quotes. The header is renamed, so the doctests
  render as code.
* reST roles (``:class:`~residual_mppi_gym.MPPIConfig```, ``:func:`fit_dynamics```): Markdown shows them as
  text. Each becomes an optional cross-reference: a link where the reference renders the target, the name in
  code where it does not (an optional reference that does not resolve is no warning). A target without the
  package's prefix is looked up beside the object (in its class for a bare ``:meth:``/``:attr:`` name, else its module);
  ``~`` shows the last part of the name only, as in Sphinx.
* reST's literal-block marker (``in Python::``): shown as one colon; the indented block after it is Markdown's
  code block already.

The docstrings are rewritten before griffe parses them; the source files are not touched.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_PACKAGE = "residual_mppi_gym"
_EXAMPLE = re.compile(r"^Example:[ \t]*$", flags=re.MULTILINE)
_LITERAL = re.compile(r"(?<=[\w)])::$", flags=re.MULTILINE)
_ROLE = re.compile(r":(?:py:)?(?P<role>class|func|mod|meth|attr|data|exc|obj):`(?P<short>~?)(?P<target>[\w.]+)(?:\(\))?`")


def _base(obj: griffe.Object, role: str, target: str = "") -> str:
    """The path a relative target is looked up in."""
    if role in ("meth", "attr") and "." not in target:
        for candidate in (obj, obj.parent):
            if isinstance(candidate, griffe.Class):
                return candidate.path
    return obj.module.path if not isinstance(obj, griffe.Module) else obj.path


def _reference(obj: griffe.Object, match: re.Match[str]) -> str:
    target = match["target"]
    if target.startswith("."):
        identifier = _base(obj, "mod") + target
    elif target == _PACKAGE or target.startswith(_PACKAGE + "."):
        identifier = target
    else:
        identifier = f"{_base(obj, match['role'], target)}.{target}"
    shown = target.rsplit(".", 1)[-1] if match["short"] else target.lstrip(".")
    return f'<autoref identifier="{identifier}" optional><code>{shown}</code></autoref>'


class SphinxSpellings(griffe.Extension):
    """Renames ``Example:`` headers to ``Examples:``, turns reST roles into optional references, drops ``::``."""

    def on_instance(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        """Rewrites the docstring of every object griffe creates, before it is parsed."""
        if obj.docstring is not None:
            text = _LITERAL.sub(":", _EXAMPLE.sub("Examples:", obj.docstring.value))
            obj.docstring.value = _ROLE.sub(lambda match: _reference(obj, match), text)
