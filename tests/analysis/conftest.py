"""Shared fixtures of the estimator tests."""

from typing import Iterator

import pytest
import torch


@pytest.fixture(autouse=True)
def one_torch_thread() -> Iterator[None]:
    # As the training runs do (train.torch_threads = 1): on a shared 2-core machine, multi-threaded
    # small ops stall on busy cores and these tests would take seconds instead of tenths.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
