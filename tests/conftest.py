"""Fixtures shared across the test packages."""

from typing import Iterator

import pytest
import torch


@pytest.fixture(autouse=True)
def one_torch_thread() -> Iterator[None]:
    """Every test runs with one intra-op thread, as the training runs do (``train.torch_threads = 1``).

    ``make test`` runs one pytest worker per core, so a second intra-op thread per worker only
    oversubscribes the cores: measured on a 2-core machine with two other processes busy, a combat
    env test took 7.8 s with two threads against 1.2 s with one. A test about threads sets its own
    count (and this fixture puts the previous one back afterwards)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
