"""The Python blocks of docs/infoplane.md run as written (each checks its own claims)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "infoplane.md"
BLOCKS = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.DOTALL)


def test_the_page_has_python_blocks():
    assert len(BLOCKS) >= 2


# the estimator block takes ~0.4 s of CPU; the one that trains, ~1.8 s: slow
@pytest.mark.parametrize("index", [pytest.param(i, marks=[pytest.mark.slow] if "reciperl.train(" in b else [])
                                   for i, b in enumerate(BLOCKS)])
def test_block_runs(index):
    exec(compile(BLOCKS[index], f"docs/infoplane.md block {index}", "exec"), {})  # noqa: S102 - the page's own code
