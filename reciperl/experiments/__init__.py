"""Experiments at scale: sweep specs, backends (local process pool, Ray) and the SQLite results store."""

from reciperl.experiments.spec import RunSpec, SweepError, SweepSpec, expand, load_spec
from reciperl.experiments.store import Store
from reciperl.experiments.sweep import plan, resume, run, status

__all__ = ["RunSpec", "SweepError", "SweepSpec", "Store", "expand", "load_spec", "plan", "run", "resume", "status"]
