"""MkDocs hook: the Benchmarks page shows the repository's BENCHMARKS.md (one file, two places).

docs/benchmarks.md holds a marker line; this hook replaces it with BENCHMARKS.md, whose image links
are written from the repository root (``docs/img/x.png``) and become relative to docs/ (``img/x.png``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

MARKER = "<!-- include: BENCHMARKS.md -->"


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    if MARKER not in markdown:
        return markdown
    text = (Path(config["config_file_path"]).parent / "BENCHMARKS.md").read_text(encoding="utf-8")
    return markdown.replace(MARKER, text.replace("](docs/", "]("))
