"""The process-wide random streams a training run owns: seeding them and saving / restoring them in a checkpoint.

A run seeds Python's, NumPy's and torch's global generators once (the networks' initialisation
draws from torch's); a checkpoint stores all three so that a resumed run draws what the
uninterrupted one would have drawn. Learners keep their own sampling generators besides these.
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch


def seed_everything(seed: int) -> None:
    """Seed Python's, NumPy's and torch's global generators with ``seed``."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def global_rng_state() -> dict[str, Any]:
    """The three global generators' states, as tensors and plain containers (loadable with ``weights_only=True``)."""
    name, keys, pos, has_gauss, cached = np.random.get_state()
    v, internal, g = random.getstate()
    return {"torch": torch.get_rng_state(),
            "numpy": {"keys": torch.as_tensor(keys.astype(np.int64)), "pos": int(pos), "has_gauss": int(has_gauss),
                      "cached": float(cached)},
            "python": [v, list(internal), g]}


def restore_global_rng_state(state: dict[str, Any]) -> None:
    """Set the three global generators to a :func:`global_rng_state`."""
    torch.set_rng_state(state["torch"])
    d = state["numpy"]
    np.random.set_state(("MT19937", d["keys"].numpy().astype(np.uint32), d["pos"], d["has_gauss"], d["cached"]))
    s = state["python"]
    random.setstate((s[0], tuple(s[1]), s[2]))


__all__ = ["global_rng_state", "restore_global_rng_state", "seed_everything"]
