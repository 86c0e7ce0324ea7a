"""Fixtures shared across the test packages."""

from typing import Iterator

import pytest
import torch


@pytest.fixture
def one_torch_thread() -> Iterator[None]:
    """One intra-op thread for the test, as the training runs use (train.torch_threads = 1): on a shared
    2-core machine multi-threaded small ops stall on busy cores. Packages of small-batch tests turn it on
    for every test in their conftest."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
