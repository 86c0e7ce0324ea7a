"""Every selfplay test runs with one torch thread (the shared `one_torch_thread` fixture of tests/conftest.py)."""

import pytest


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread: None) -> None:
    """Small batches: one intra-op thread (two cost more than they give on a shared 2-core machine)."""
