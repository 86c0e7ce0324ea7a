"""Dotted-key access to recipes: overrides, dict/YAML round trips, validation and diffs.

All recipe construction goes through :func:`from_dict`, which rejects unknown keys (naming the nearest
valid ones), coerces and type-checks values, and finally calls :func:`validate` for value ranges and
impossible combinations.
"""

from __future__ import annotations

import dataclasses
import difflib
import typing
from pathlib import Path
from typing import Any

import yaml

from reciperl.recipe.config import Recipe, leaves


class RecipeError(ValueError):
    """A recipe key or value is invalid; the message names the key and the fix."""


def _nearest(key: str, candidates: list[str]) -> str:
    # keys sharing the last component first (e.g. 'lam' -> 'advantage.lam'), then spelling neighbours
    tail = key.rsplit(".", 1)[-1]
    near = [c for c in candidates if c.rsplit(".", 1)[-1] == tail]
    near += [c for c in difflib.get_close_matches(key, candidates, n=3, cutoff=0.5) if c not in near]
    near = near[:3]
    return f" Did you mean: {', '.join(near)}?" if near else ""


def to_dict(recipe: Recipe) -> dict[str, Any]:
    """Nested plain-Python dict (tuples become lists) suitable for YAML."""

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        return v

    return conv(recipe)


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _coerce(key: str, value: Any, f: dataclasses.Field, hint: Any) -> Any:
    """Coerce a YAML/CLI value to the field's declared type, or raise a RecipeError."""
    origin = typing.get_origin(hint)
    try:
        if hint is bool:
            if isinstance(value, bool):
                return value
            if isinstance(value, str) and value.lower() in ("true", "false", "yes", "no", "on", "off", "1", "0"):
                return value.lower() in ("true", "yes", "on", "1")
            if isinstance(value, int) and value in (0, 1):
                return bool(value)
            raise TypeError
        if hint is int:
            if isinstance(value, bool):
                raise TypeError
            if isinstance(value, float) and value.is_integer():
                return int(value)
            if isinstance(value, str):
                return int(float(value)) if float(value).is_integer() else int(value)
            if isinstance(value, int):
                return value
            raise TypeError
        if hint is float:
            if isinstance(value, bool):
                raise TypeError
            return float(value)
        if hint is str:
            if not isinstance(value, str):
                raise TypeError
            choices = f.metadata.get("choices")
            if choices and value not in choices:
                raise RecipeError(
                    f"{key}={value!r} is not valid; choose one of {', '.join(choices)}."
                    + _nearest(value, list(choices)).replace("Did you mean", "Nearest")
                )
            return value
        if origin is tuple:
            if isinstance(value, str):
                value = [v for v in value.replace("[", "").replace("]", "").replace("(", "").replace(")", "").split(",") if v.strip()]
            if isinstance(value, int) and not isinstance(value, bool):
                value = [value]
            return tuple(int(v) for v in value)
    except RecipeError:
        raise
    except (TypeError, ValueError):
        pass
    name = getattr(hint, "__name__", str(hint))
    raise RecipeError(f"{key}={value!r} has the wrong type; expected {name} (e.g. {key}={_example(f)}).")


def _example(f: dataclasses.Field) -> str:
    d = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
    if isinstance(d, tuple):
        return ",".join(str(x) for x in d)
    return str(d).lower() if isinstance(d, bool) else str(d)


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def from_dict(d: dict[str, Any] | None, base: Recipe | None = None) -> Recipe:
    """Build a recipe from a (possibly partial) nested or dotted dict on top of ``base``."""
    base = base or Recipe()
    flat = flatten(d or {})
    valid = leaves(base)
    unknown = [k for k in flat if k not in valid]
    if unknown:
        k = unknown[0]
        raise RecipeError(f"unknown recipe key '{k}'.{_nearest(k, list(valid))} (`reciperl recipe show NAME` lists every key)")
    return validate(_replace(base, flat))


def _replace(obj: Any, flat: dict[str, Any], prefix: str = "") -> Any:
    changes: dict[str, Any] = {}
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        key = f"{prefix}{f.name}"
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            if any(k.startswith(key + ".") for k in flat):
                changes[f.name] = _replace(v, flat, key + ".")
        elif key in flat:
            changes[f.name] = _coerce(key, flat[key], f, hints[f.name])
    return dataclasses.replace(obj, **changes) if changes else obj


def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """``["advantage.lam=0.9", ...]`` -> ``{"advantage.lam": 0.9}`` (values parsed as YAML scalars)."""
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise RecipeError(f"override '{item}' must look like key=value, e.g. advantage.lam=0.9")
        k, v = item.split("=", 1)
        try:
            val = yaml.safe_load(v) if v.strip() else ""
        except yaml.YAMLError:
            val = v
        if isinstance(val, str):  # YAML 1.1 reads '1e-3' as a string
            try:
                val = float(val)
            except ValueError:
                pass
        out[k.strip()] = val
    return out


def apply_overrides(recipe: Recipe, overrides: dict[str, Any] | list[str] | None) -> Recipe:
    if isinstance(overrides, list):
        overrides = parse_overrides(overrides)
    return from_dict(overrides or {}, base=recipe)


def get(recipe: Recipe, key: str) -> Any:
    valid = leaves(recipe)
    if key not in valid:
        raise RecipeError(f"unknown recipe key '{key}'.{_nearest(key, list(valid))}")
    return valid[key][0]


def read_yaml_mapping(path: str | Path, what: str = "recipe file", error: type[Exception] = RecipeError,
                      expected: str = "a mapping of recipe keys", allow_empty: bool = True) -> dict[str, Any]:
    """``yaml.safe_load`` a file that must hold a mapping; every failure is one ``error`` naming the file."""
    path = Path(path)
    if not path.exists():
        raise error(f"{what} {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise error(f"{what} {path} is not valid YAML: {e}") from None
    if data is None and allow_empty:
        return {}
    if not isinstance(data, dict):
        raise error(f"{what} {path} must hold {expected}, not {type(data).__name__}")
    return data


def load_yaml(path: str | Path, base: Recipe | None = None) -> Recipe:
    return from_dict(read_yaml_mapping(path), base=base)


def save_yaml(recipe: Recipe, path: str | Path) -> None:
    Path(path).write_text(to_yaml(recipe))


def to_yaml(recipe: Recipe) -> str:
    return yaml.safe_dump(to_dict(recipe), sort_keys=False)


def diff(a: Recipe, b: Recipe) -> list[tuple[str, Any, Any]]:
    """Leaf keys whose values differ: ``[(key, value_in_a, value_in_b)]``."""
    la, lb = leaves(a), leaves(b)
    return [(k, la[k][0], lb[k][0]) for k in la if la[k][0] != lb[k][0] and k not in ("name", "description")]


def validate(r: Recipe) -> Recipe:
    """Value ranges and impossible combinations; raises RecipeError naming the fix."""

    def need(cond: bool, msg: str) -> None:
        if not cond:
            raise RecipeError(msg)

    need(r.rollout.num_envs >= 1, "rollout.num_envs must be >= 1")
    need(r.rollout.steps_per_env >= 1, "rollout.steps_per_env must be >= 1")
    need(0.0 <= r.rollout.gamma <= 1.0, "rollout.gamma must be in [0, 1]")
    need(0.0 <= r.advantage.lam <= 1.0, "advantage.lam must be in [0, 1]")
    need(r.advantage.rho_bar > 0 and r.advantage.c_bar > 0, "advantage.rho_bar and advantage.c_bar must be > 0")
    need(r.objective.clip_eps > 0, "objective.clip_eps must be > 0")
    need(r.update.epochs >= 1, "update.epochs must be >= 1")
    need(r.update.minibatches >= 0 and r.update.minibatch_size >= 0, "update.minibatches / minibatch_size must be >= 0")
    need(
        r.update.minibatches > 0 or r.update.minibatch_size > 0,
        "set update.minibatches > 0 or update.minibatch_size > 0",
    )
    batch = r.rollout.num_envs * r.rollout.steps_per_env
    if r.update.minibatches > 0:
        need(r.update.minibatches <= batch, f"update.minibatches={r.update.minibatches} exceeds the batch size {batch}")
    else:
        need(r.update.minibatch_size <= batch, f"update.minibatch_size={r.update.minibatch_size} exceeds the batch size {batch}")
    need(r.lr.lr > 0, "lr.lr must be > 0")
    need(r.value.lr > 0, "value.lr must be > 0")
    need(r.value.epochs >= 1 and r.value.minibatches >= 1, "value.epochs and value.minibatches must be >= 1")
    need(r.trust_region.target_kl > 0, "trust_region.target_kl must be > 0")
    need(r.trust_region.delta > 0, "trust_region.delta must be > 0")
    need(r.trust_region.fvp_subsample >= 1, "trust_region.fvp_subsample must be >= 1")
    need(r.trust_region.cg_iters >= 1, "trust_region.cg_iters must be >= 1")
    need(0 < r.trust_region.backtrack_ratio < 1, "trust_region.backtrack_ratio must be in (0, 1)")
    need(r.noise.std_init > 0 and r.noise.std_final > 0, "noise.std_init and noise.std_final must be > 0")
    need(r.noise.log_std_min < r.noise.log_std_max, "noise.log_std_min must be < noise.log_std_max")
    need(r.code_level.grad_clip >= 0, "code_level.grad_clip must be >= 0 (0 = off)")
    need(r.code_level.entropy_coef >= 0, "code_level.entropy_coef must be >= 0")
    need(len(r.network.hidden) >= 1 and all(h > 0 for h in r.network.hidden), "network.hidden must list positive sizes, e.g. 64,64")
    cnn = (r.network.cnn_filters, r.network.cnn_kernels, r.network.cnn_strides)
    need(len({len(x) for x in cnn}) == 1 and len(cnn[0]) >= 1,
         "network.cnn_filters, network.cnn_kernels and network.cnn_strides need the same number (>= 1) of entries, one per layer")
    need(all(v > 0 for x in cnn for v in x), "network.cnn_filters, cnn_kernels and cnn_strides must be positive")
    need(r.train.total_steps >= 1, "train.total_steps must be >= 1")
    need(r.train.eval_episodes >= 1, "train.eval_episodes must be >= 1")
    need(r.train.torch_threads >= 1, "train.torch_threads must be >= 1")
    if r.trust_region.kind in ("natural", "trpo"):
        need(
            r.value.optimizer == "separate",
            f"trust_region.kind={r.trust_region.kind} takes one full-batch natural-gradient step for the policy; "
            "set value.optimizer=separate so the value function has its own optimiser",
        )
        need(
            r.objective.kind in ("iwpg", "vanilla"),
            f"trust_region.kind={r.trust_region.kind} maximises the importance-weighted surrogate; "
            "set objective.kind=iwpg",
        )
    if r.lr.schedule == "kl_adaptive":
        need(r.trust_region.kind not in ("natural", "trpo"), "lr.schedule=kl_adaptive has no learning rate to adapt under a natural-gradient step; use lr.schedule=constant")
    if r.objective.kind == "vanilla":
        need(
            r.update.epochs == 1 and r.trust_region.kind == "none",
            "objective.kind=vanilla (REINFORCE / A2C) is only unbiased on fresh data: set update.epochs=1 and "
            "trust_region.kind=none, or use objective.kind=iwpg for several steps",
        )
    return r
