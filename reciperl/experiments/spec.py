"""Sweep specs: a YAML file -> typed :class:`SweepSpec` -> the list of :class:`RunSpec` it expands to.

A sweep file names a base recipe, environments, seeds, grid axes over dotted recipe keys, random
ingredient toggles and a budget::

    name: exp-a-mini
    base: sipga-iwpg              # preset name or a recipe YAML path (relative to this file)
    envs: [CartPole-v1]
    seeds: 2                      # a count (0, 1) or an explicit list [0, 7]
    steps: 20000                  # env steps per run
    eval_episodes: 32             # deterministic evaluation episodes of the final score
    grid:                         # cartesian product of the axes
      lr.lr: [1.0e-4, 5.0e-4]
      update.epochs: [10, 20]
    toggles:                      # each switched on with probability p, per run
      - code_level.obs_norm       # a boolean key: on = true, off = false
      - {name: adv_norm, on: {code_level.adv_norm: batch}, off: {code_level.adv_norm: none}}
    toggle_p: 0.5
    toggle_seed: 0
    runs_per_cell: 4              # toggle draws per grid cell
    overrides: {rollout.num_envs: 2}

Expansion order is env -> grid cell -> draw -> seed. The toggle draws come from one
``numpy.random.default_rng(toggle_seed)`` as a (cells x runs_per_cell x toggles) matrix of uniforms
drawn at full scale, so a ``--scale``d sweep keeps the first draws of each cell and every draw is
reproducible; each run records its draw. Every expanded run's overrides are validated against the
recipe at plan time, so a bad key or value fails before anything runs.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from reciperl.recipe.config import Recipe, leaves
from reciperl.recipe.overrides import RecipeError, apply_overrides, did_you_mean, flatten, is_recipe_key
from reciperl.recipe.registry import load_recipe


class SweepError(ValueError):
    """A sweep file is invalid; the message names the file, the key and the fix."""


TOP_KEYS = (
    "name", "description", "base", "envs", "env", "seeds", "steps", "eval_episodes", "grid", "toggles",
    "toggle_p", "toggle_seed", "runs_per_cell", "overrides", "checkpoint_every",
)
# keys the sweep sets itself at run time; a sweep file sets them through its own top-level keys
RESERVED = {"train.total_steps": "steps", "train.eval_episodes": "eval_episodes", "train.checkpoint_every": "checkpoint_every"}


@dataclass(frozen=True)
class Toggle:
    """A random ingredient switch: ``on`` overrides with probability ``p``, else ``off``."""

    name: str
    on: dict[str, Any]
    off: dict[str, Any]
    p: float

    @property
    def keys(self) -> list[str]:
        return list(dict.fromkeys([*self.on, *self.off]))


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep; ``overrides`` is everything it changes on top of the base recipe."""

    run_id: str
    env: str
    seed: int
    base: str
    overrides: dict[str, Any]
    cell: dict[str, Any]
    toggles: dict[str, bool]
    draw: int
    steps: int
    eval_episodes: int
    checkpoint_every: int | None

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "RunSpec":
        return cls(**{k: d[k] for k in cls.__dataclass_fields__})


@dataclass(frozen=True)
class SweepSpec:
    name: str
    base: str  # what load_recipe takes: a preset name or a (resolved) YAML path
    envs: list[str]
    seeds: list[int]
    steps: int
    base_id: str = ""  # the base as written in the file (run ids do not depend on where it lives)
    grid: dict[str, list[Any]] = field(default_factory=dict)
    toggles: list[Toggle] = field(default_factory=list)
    runs_per_cell: int = 1
    eval_episodes: int = 32
    overrides: dict[str, Any] = field(default_factory=dict)
    toggle_seed: int = 0
    checkpoint_every: int | None = None  # iterations; None = about 20 checkpoints per run
    description: str = ""
    scale: float = 1.0
    full_steps: int = 0
    full_runs_per_cell: int = 0
    path: Path | None = None
    text: str = ""

    @property
    def cells(self) -> list[dict[str, Any]]:
        keys = list(self.grid)
        return [dict(zip(keys, vals)) for vals in itertools.product(*(self.grid[k] for k in keys))]

    @property
    def num_runs(self) -> int:
        return len(self.envs) * len(self.cells) * self.runs_per_cell * len(self.seeds)


# --------------------------------------------------------------------------------------- parsing
def load_spec(file: str | Path, scale: float = 1.0) -> SweepSpec:
    """Read and validate a sweep file (structure only; :func:`expand` validates the recipes)."""
    path = Path(file)
    if not path.is_file():
        raise SweepError(f"sweep file {path} does not exist")
    text = path.read_text()
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise SweepError(f"sweep file {path} is not valid YAML: {e}") from None
    except RecursionError:
        raise SweepError(f"sweep file {path} nests too deeply for the YAML parser") from None
    from reciperl.recipe.overrides import check_yaml_tree

    check_yaml_tree(data, f"sweep file {path}", SweepError)  # recursive anchors, alias bombs
    return parse_spec(data, path=path, text=text, scale=scale)


def parse_spec(data: Any, path: Path | None = None, text: str = "", scale: float = 1.0) -> SweepSpec:
    where = f"sweep file {path}" if path else "sweep spec"

    def err(msg: str) -> SweepError:
        return SweepError(f"{where}: {msg}")

    if not isinstance(data, dict):
        raise err(f"must be a mapping of sweep keys ({', '.join(TOP_KEYS)}), not {type(data).__name__}")
    unknown = [k for k in data if k not in TOP_KEYS]
    if unknown:
        k = str(unknown[0])
        raise err(f"unknown key '{k}'.{did_you_mean(k, list(TOP_KEYS))} Valid keys: {', '.join(TOP_KEYS)}")
    if not (isinstance(scale, (int, float)) and 0 < scale <= 1):
        raise err(f"--scale must be in (0, 1], got {scale}")

    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        raise err("'name' is required (a string; the sweep lives in sweeps/<name>/)")
    if not all(c.isalnum() or c in "_.-" for c in name) or name in (".", ".."):
        raise err(f"name {name!r} may only contain letters, digits, '_', '.', '-'")
    base = data.get("base")
    if not isinstance(base, str) or not base.strip():
        raise err("'base' is required: a recipe preset name (reciperl recipe list) or a recipe YAML path")
    base_id = base
    if base.endswith((".yaml", ".yml")) and path is not None and not Path(base).is_absolute():
        if (path.parent / base).is_file():
            base = str(path.parent / base)

    if "env" in data and "envs" in data:
        raise err("give either 'env' or 'envs', not both")
    envs = data.get("envs", data.get("env"))
    if isinstance(envs, str):
        envs = [envs]
    if envs is None:
        raise err("'envs' is required: a list of environment ids, e.g. [CartPole-v1]")
    if not isinstance(envs, list) or not envs:
        raise err("'envs' must be a non-empty list of environment ids")
    if not all(isinstance(e, str) and e for e in envs):
        raise err(f"'envs' must hold environment id strings, got {envs!r}")
    if len(set(envs)) != len(envs):
        dup = next(e for e in envs if envs.count(e) > 1)
        raise err(f"environment '{dup}' is listed twice in 'envs'")

    seeds = data.get("seeds", 1)
    if isinstance(seeds, bool) or not isinstance(seeds, (int, list)):
        raise err(f"'seeds' must be a count or a list of integers, got {seeds!r}")
    if isinstance(seeds, int):
        if seeds < 1:
            raise err(f"'seeds: {seeds}' must be a positive count (or a list of seeds)")
        seeds = list(range(seeds))
    if not seeds:
        raise err("'seeds' is an empty list; give at least one seed")
    if not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
        raise err(f"'seeds' must be non-negative integers, got {seeds!r}")
    if len(set(seeds)) != len(seeds):
        dup = next(s for s in seeds if seeds.count(s) > 1)
        raise err(f"duplicate seed {dup} in 'seeds' (each seed once; duplicate runs would be identical)")

    if "steps" not in data:
        raise err("'steps' (env steps per run) is required")
    steps = _positive_int(data["steps"], "steps", err)
    eval_episodes = _positive_int(data.get("eval_episodes", 32), "eval_episodes", err)
    runs_per_cell = _positive_int(data.get("runs_per_cell", 1), "runs_per_cell", err)
    ck = data.get("checkpoint_every")
    checkpoint_every = None if ck is None else _positive_int(ck, "checkpoint_every", err)
    toggle_seed = data.get("toggle_seed", 0)
    if isinstance(toggle_seed, bool) or not isinstance(toggle_seed, int) or toggle_seed < 0:
        raise err(f"'toggle_seed' must be a non-negative integer, got {toggle_seed!r}")
    default_p = _probability(data.get("toggle_p", 0.5), "toggle_p", err)

    overrides = data.get("overrides") or {}
    if not isinstance(overrides, dict):
        raise err("'overrides' must be a mapping of dotted recipe keys to values")
    overrides = flatten(overrides)

    grid = data.get("grid") or {}
    if "grid" in data and not grid:
        raise err("'grid' is empty; give at least one axis (dotted key: [values]) or remove it")
    if not isinstance(grid, dict):
        raise err("'grid' must be a mapping of dotted recipe keys to lists of values")
    grid = {str(k): v for k, v in grid.items()}
    for k, vals in grid.items():
        if isinstance(vals, dict):
            raise err(f"grid axis '{k}' must be a list of values; nest keys with dots (e.g. lr.lr), not mappings")
        if not isinstance(vals, list):
            raise err(f"grid axis '{k}' must be a list of values, got {vals!r}")
        if not vals:
            raise err(f"grid axis '{k}' is an empty list; give at least one value")
        if len({json.dumps(v, sort_keys=True, default=str) for v in vals}) != len(vals):
            raise err(f"grid axis '{k}' lists a value twice: {vals!r}")

    raw_toggles = data.get("toggles") or []
    if "toggles" in data and not raw_toggles:
        raise err("'toggles' is empty; list at least one boolean key or remove it")
    if not isinstance(raw_toggles, list):
        raise err("'toggles' must be a list of boolean dotted keys (or {name, on, off, p} mappings)")
    toggles = [_toggle(t, default_p, err) for t in raw_toggles]

    # conflicts: every key is set by at most one of overrides / grid / toggles
    names = [t.name for t in toggles]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise err(f"toggle '{dup}' is listed twice")
    owner: dict[str, str] = {}
    for k in overrides:
        owner[k] = "in 'overrides'"
    for k in grid:
        if k in owner:
            raise err(f"'{k}' is both in 'overrides' and a grid axis: conflicting settings; keep one")
        owner[k] = "a grid axis"
    for t in toggles:
        for k in t.keys:
            if k in owner:
                what = owner[k]
                raise err(f"'{k}' is both {what} and a toggle ('{t.name}'): conflicting settings; keep one")
            owner[k] = f"a toggle ('{t.name}')"
    for k, top in RESERVED.items():
        if k in owner:
            raise err(f"'{k}' is set by the sweep's '{top}' key; set '{top}:' instead ('{k}' is {owner[k]})")

    full_steps, full_rpc = steps, runs_per_cell
    if scale != 1:
        steps = max(1, round(steps * scale))
        runs_per_cell = max(1, round(runs_per_cell * scale))
    return SweepSpec(
        name=name, base=base, base_id=base_id, envs=list(envs), seeds=list(seeds), steps=steps, grid=grid, toggles=toggles,
        runs_per_cell=runs_per_cell, eval_episodes=eval_episodes, overrides=overrides, toggle_seed=toggle_seed,
        checkpoint_every=checkpoint_every, description=str(data.get("description", "")), scale=float(scale),
        full_steps=full_steps, full_runs_per_cell=full_rpc, path=path, text=text,
    )


def _positive_int(v: Any, key: str, err) -> int:  # noqa: ANN001
    if isinstance(v, str):  # YAML 1.1 reads 1e6 as a string
        try:
            v = float(v)
        except ValueError:
            raise err(f"'{key}' must be a positive integer, got {v!r}") from None
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if isinstance(v, bool) or not isinstance(v, int):
        raise err(f"'{key}' must be a positive integer, got {v!r}")
    if v <= 0:
        raise err(f"'{key}: {v}' must be positive")
    return v


def _probability(v: Any, key: str, err) -> float:  # noqa: ANN001
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 1:
        raise err(f"'{key}' must be a probability in [0, 1], got {v!r}")
    return float(v)


def _toggle(t: Any, default_p: float, err) -> Toggle:  # noqa: ANN001
    if isinstance(t, str):
        return Toggle(name=t, on={t: True}, off={t: False}, p=default_p)
    if isinstance(t, dict):
        # YAML 1.1 reads the bare keys on/off as the booleans true/false
        t = {("on" if k is True else "off" if k is False else k): v for k, v in t.items()}
        bad = [k for k in t if k not in ("name", "key", "on", "off", "p")]
        if bad:
            raise err(f"toggle {t!r}: unknown field '{bad[0]}' (a toggle is a boolean key, or a mapping with "
                      "key/name, on, off and optional p)")
        p = _probability(t.get("p", default_p), "p", err)
        if "key" in t:  # {key: code_level.adv_norm, on: batch, off: none}
            key = t["key"]
            if "on" not in t or "off" not in t:
                if set(t) - {"key", "p", "name"}:
                    raise err(f"toggle '{key}' needs both 'on' and 'off' values")
                return Toggle(name=str(t.get("name", key)), on={key: True}, off={key: False}, p=p)
            if isinstance(t["on"], dict) or isinstance(t["off"], dict):
                raise err(f"toggle '{key}': with 'key', 'on' and 'off' are values (use 'name' with mappings instead)")
            return Toggle(name=str(t.get("name", key)), on={key: t["on"]}, off={key: t["off"]}, p=p)
        if "name" in t and isinstance(t.get("on"), dict):
            off = t.get("off") or {}
            if not isinstance(off, dict):
                raise err(f"toggle '{t['name']}': 'off' must be a mapping of dotted keys like 'on'")
            on, off = flatten(t["on"]), flatten(off)
            if not on:
                raise err(f"toggle '{t['name']}': 'on' is empty")
            missing = [k for k in on if k not in off]
            if missing:
                raise err(f"toggle '{t['name']}': 'off' must give a value for every key of 'on' (missing {missing[0]})")
            extra = [k for k in off if k not in on]
            if extra:
                raise err(f"toggle '{t['name']}': 'off' sets '{extra[0]}' that 'on' does not")
            return Toggle(name=str(t["name"]), on=on, off=off, p=p)
        raise err(f"toggle {t!r} must be a boolean dotted key, {{key, on, off}} or {{name, on: {{...}}, off: {{...}}}}")
    raise err(f"toggle {t!r} must be a dotted recipe key (string)")


# --------------------------------------------------------------------------------------- expansion
def draw_toggles(spec: SweepSpec) -> np.ndarray:
    """Boolean (cells x runs_per_cell x toggles) matrix; the first draws of the full-scale matrix."""
    n_cells, n_t = len(spec.cells), len(spec.toggles)
    full = max(spec.full_runs_per_cell, spec.runs_per_cell)
    u = np.random.default_rng(spec.toggle_seed).random((n_cells, full, n_t))
    p = np.array([t.p for t in spec.toggles], dtype=float).reshape(1, 1, n_t)
    return (u < p)[:, : spec.runs_per_cell]


def run_id(env: str, seed: int, base: str, overrides: dict[str, Any], draw: int, steps: int, eval_episodes: int) -> str:
    key = json.dumps({"env": env, "seed": seed, "base": base, "overrides": overrides, "draw": draw,
                      "steps": steps, "eval_episodes": eval_episodes}, sort_keys=True, default=str)
    return hashlib.sha1(key.encode()).hexdigest()[:12]


def base_recipe(spec: SweepSpec) -> Recipe:
    try:
        return load_recipe(spec.base)
    except RecipeError as e:
        raise SweepError(f"{_where(spec)}: base: {e}") from None


def expand(spec: SweepSpec) -> list[RunSpec]:
    """All runs of ``spec``; validates every distinct override set against the base recipe."""
    base = base_recipe(spec)
    valid = leaves(base)
    where = _where(spec)
    # every key first, so the message names the key and where it came from
    sources = [("overrides", k) for k in spec.overrides] + [("grid axis", k) for k in spec.grid]
    sources += [(f"toggle '{t.name}'", k) for t in spec.toggles for k in t.keys]
    for what, k in sources:
        if not is_recipe_key(k, valid):
            raise SweepError(f"{where}: {what}: unknown recipe key '{k}'.{did_you_mean(k, list(valid))} "
                             "(`reciperl recipe show NAME` lists every key)")
    for t in spec.toggles:
        for k in t.keys:
            if k in valid and t.on[k] is True and t.off.get(k) is False and not isinstance(valid[k][0], bool):
                raise SweepError(
                    f"{where}: toggle '{k}' is not a boolean key (it holds {valid[k][0]!r}); give its values, "
                    f"e.g. {{key: {k}, on: ..., off: {valid[k][0]!r}}}")
    for env in spec.envs:
        check_env(env, where)
    draws = draw_toggles(spec)
    cells = spec.cells
    typed: dict[str, dict[str, Any]] = {}  # raw overrides json -> coerced overrides (validated once)
    runs: list[RunSpec] = []
    for env in spec.envs:
        for ci, cell in enumerate(cells):
            for d in range(spec.runs_per_cell):
                tog = {t.name: bool(draws[ci, d, ti]) for ti, t in enumerate(spec.toggles)}
                ov: dict[str, Any] = dict(spec.overrides)
                ov.update(cell)
                for t in spec.toggles:
                    ov.update(t.on if tog[t.name] else t.off)
                raw = json.dumps(ov, sort_keys=True, default=str)
                if raw not in typed:
                    typed[raw] = _validate(base, ov, cell, tog, where)
                ov = typed[raw]
                _check_env_options(env, ov, where)
                cell_t = {k: ov[k] for k in cell}
                for seed in spec.seeds:
                    rid = run_id(env, seed, spec.base_id, ov, d, spec.steps, spec.eval_episodes)
                    runs.append(RunSpec(rid, env, seed, spec.base_id, ov, cell_t, tog, d, spec.steps,
                                        spec.eval_episodes, spec.checkpoint_every))
    return runs


def _check_env_options(env: str, ov: dict[str, Any], where: str) -> None:
    """A run's ``env.*`` keys against the env's constructor, at plan time (not in a worker)."""
    opts = {k[4:]: v for k, v in ov.items() if k.startswith("env.")}
    if not opts:
        return
    from reciperl.envs.multiagent import MULTIAGENT_ENVS
    from reciperl.envs.registry import env_kwargs

    try:
        if env in MULTIAGENT_ENVS:  # a self-play env: its class takes the options
            from reciperl.envs.options import resolve_options

            resolve_options(MULTIAGENT_ENVS[env](), opts, env)
        else:
            env_kwargs(env, opts)
    except ValueError as e:
        raise SweepError(f"{where}: {e}") from None


def check_env(env: str, where: str = "sweep") -> None:
    """Fail at plan time on an environment id that is not registered (native or Gymnasium)."""
    import difflib

    import gymnasium as gym

    from reciperl.envs.multiagent import MULTIAGENT_ENVS
    from reciperl.envs.registry import NATIVE

    if env in NATIVE or env in MULTIAGENT_ENVS:  # a multi-agent id runs as a self-play run
        return
    try:
        gym.spec(env)
    except gym.error.Error:
        ids = list(NATIVE) + [k for k in gym.registry if isinstance(k, str)]
        near = difflib.get_close_matches(env, ids, n=3, cutoff=0.6)
        hint = f" Did you mean: {', '.join(near)}?" if near else ""
        raise SweepError(f"{where}: unknown environment '{env}'.{hint}") from None


def make_check(env: str, where: str = "sweep") -> None:
    """Build one copy of ``env`` (catches a missing optional dependency before any run starts)."""
    from reciperl.envs.gym_adapter import EnvError
    from reciperl.envs.multiagent import MULTIAGENT_ENVS, make_multiagent_env
    from reciperl.envs.registry import make_vec_env

    try:
        (make_multiagent_env if env in MULTIAGENT_ENVS else make_vec_env)(env, 1).close()
    except EnvError as e:
        raise SweepError(f"{where}: {e}") from None


def _validate(base: Recipe, ov: dict[str, Any], cell: dict[str, Any], tog: dict[str, bool], where: str) -> dict[str, Any]:
    try:
        r = apply_overrides(base, ov)
    except RecipeError as e:
        desc = ", ".join(f"{k}={v}" for k, v in cell.items())
        if tog:
            desc += (", " if desc else "") + "toggles " + ",".join(f"{k}={int(v)}" for k, v in tog.items())
        raise SweepError(f"{where}: run with {desc or 'the base overrides'}: {e}") from None
    vals = leaves(r)
    return {k: _plain(vals[k][0]) for k in ov}


def _plain(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def _where(spec: SweepSpec) -> str:
    return f"sweep file {spec.path}" if spec.path else f"sweep '{spec.name}'"


def runtime_overrides(run: RunSpec, batch_size: int) -> dict[str, Any]:
    """What the sweep sets at run time on top of the run's overrides: budget, threads, checkpoints."""
    iters = math.ceil(run.steps / batch_size)
    every = run.checkpoint_every or max(1, iters // 20)
    return {"train.total_steps": run.steps, "train.eval_episodes": run.eval_episodes, "train.checkpoint_every": every}


def build_recipe(run: RunSpec, base: Recipe) -> Recipe:
    """The exact recipe a run trains: base + one torch thread + the run's overrides + budget."""
    r = base
    r = apply_overrides(r, {"train.torch_threads": 1})
    r = apply_overrides(r, run.overrides)
    batch = r.rollout.num_envs * r.rollout.steps_per_env
    return apply_overrides(r, runtime_overrides(run, batch))


__all__ = ["SweepError", "SweepSpec", "RunSpec", "Toggle", "load_spec", "parse_spec", "expand", "draw_toggles",
           "build_recipe", "run_id"]
