"""MkDocs hook: a link from docs/ to an existing file beside it (``../CHANGELOG.md``) is not a warning.

The pages are written for GitHub, where such a link works; the site holds docs/ only, so MkDocs reports the
link as "not found among documentation files", a warning that ``--strict`` turns into an error. This hook
lowers that report to info when the link leaves docs/ and its target exists in the repository; a link inside
docs/ that is broken, or one leaving docs/ to a file that does not exist, stays a warning.
"""

from __future__ import annotations

import logging
import posixpath
import re
from pathlib import Path
from typing import Any

_NOT_FOUND = re.compile(r"Doc file '(?P<page>[^']+)' contains a link '(?P<url>[^']+)', but the target .*not found")
_docs_dir = Path("docs")


class _OutsideLinks(logging.Filter):
    """Lowers "not found" link warnings to info for existing files outside docs/."""

    def filter(self, record: logging.LogRecord) -> bool:
        match = _NOT_FOUND.match(record.getMessage()) if record.levelno == logging.WARNING else None
        if match:
            path = match["url"].split("#", 1)[0]
            target = posixpath.normpath(posixpath.join(posixpath.dirname(match["page"]), path))
            if target.startswith("../") and (_docs_dir / target).is_file():
                record.levelno, record.levelname = logging.INFO, "INFO"
        return True


def on_config(config: Any) -> Any:
    """Installs the filter on the logger that reports page links (mkdocs.structure.pages)."""
    global _docs_dir
    _docs_dir = Path(config["docs_dir"])
    logger = logging.getLogger("mkdocs.structure.pages")
    if not any(isinstance(f, _OutsideLinks) for f in logger.filters):
        logger.addFilter(_OutsideLinks())
    return config
