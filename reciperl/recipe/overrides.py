"""Dotted-key access to recipes: overrides, dict/YAML round trips, validation and diffs.

All recipe construction goes through :func:`from_dict`, which rejects unknown keys (naming the nearest
valid ones), coerces and type-checks values, and finally calls :func:`validate` for value ranges and
impossible combinations.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import typing
from pathlib import Path
from typing import Any

import yaml

from reciperl.optim.schedules import LR_SCHEDULES
from reciperl.recipe.config import ENV_SECTION, Recipe, leaves
from reciperl.trust_region import TRUST_REGIONS


class RecipeError(ValueError):
    """A recipe key or value is invalid; the message names the key and the fix."""


def did_you_mean(key: str, candidates: list[str]) -> str:
    """`` Did you mean: a, b?`` naming up to three of ``candidates`` nearest to the unknown ``key``, or ``""``.

    Keys sharing the last dotted component come first (``lam`` -> ``advantage.lam``), then spelling
    neighbours. Public because every "unknown key" error of the recipe and experiment files ends with
    it (``reciperl.experiments.spec`` uses it too), so they all suggest alike.
    """
    tail = key.rsplit(".", 1)[-1]
    near = [c for c in candidates if c.rsplit(".", 1)[-1] == tail]
    near += [c for c in difflib.get_close_matches(key, candidates, n=3, cutoff=0.5) if c not in near]
    near = near[:3]
    return f" Did you mean: {', '.join(near)}?" if near else ""


def to_dict(recipe: Recipe) -> dict[str, Any]:
    """Nested plain-Python dict (tuples become lists) suitable for YAML."""

    def conv(v: Any) -> Any:
        if isinstance(v, Recipe):
            d = {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
            d[ENV_SECTION] = {k: conv(x) for k, x in v.env}
            return d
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
                    + did_you_mean(value, list(choices)).replace("Did you mean", "Nearest")
                )
            return value
        if origin is tuple:
            if isinstance(value, str):
                value = [v for v in value.replace("[", "").replace("]", "").replace("(", "").replace(")", "").split(",") if v.strip()]
            if isinstance(value, int) and not isinstance(value, bool):
                value = [value]
            if typing.get_args(hint)[:1] == (str,):  # names (observation groups)
                if not all(isinstance(v, str) and v.strip() for v in value):
                    raise TypeError
                return tuple(v.strip() for v in value)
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


def from_dict(d: dict[str, Any] | None, base: Recipe | None = None, check_device_available: bool = True) -> Recipe:
    """Build a recipe from a (possibly partial) nested or dotted dict on top of ``base``.

    ``check_device_available=False`` accepts a ``train.device`` this machine lacks (see :func:`validate`).
    """
    if d is not None and not isinstance(d, dict):  # e.g. a recipe read from a crafted checkpoint
        raise RecipeError(f"a recipe is a mapping of sections (rollout, objective, ...), not a {type(d).__name__}")
    base = base or Recipe()
    flat = flatten(d or {})
    valid = leaves(base)
    unknown = [k for k in flat if not is_recipe_key(k, valid)]
    if unknown:
        k = unknown[0]
        raise RecipeError(f"unknown recipe key '{k}'.{did_you_mean(k, list(valid))} (`reciperl recipe show NAME` lists every key)")
    return validate(_replace(base, flat), check_device_available=check_device_available)


#: Recipe keys added after checkpoints were first written, each with the value that reproduces what a
#: checkpoint saved before the key existed computed, where that is not the key's default: a saved recipe
#: is a complete ``to_dict``, so a key it lacks is one its run never had.
SAVED_RECIPE_LEGACY: dict[str, Any] = {
    "network.cnn_periodic_padding": "zeros",  # the CNN zero-padded every axis, the LiDAR's azimuths included
    "code_level.obs_norm_std_floor": 0.0,  # the normaliser divided by sqrt(var + eps), without a floor
}


def from_saved_dict(d: dict[str, Any], check_device_available: bool = True) -> Recipe:
    """The recipe saved in a checkpoint: :func:`from_dict` on the defaults, the keys it lacks set to their
    :data:`SAVED_RECIPE_LEGACY` values (an older run is rebuilt as it trained, not with newer defaults)."""
    flat = flatten(d or {})
    for k, v in SAVED_RECIPE_LEGACY.items():
        flat.setdefault(k, v)
    return from_dict(flat, check_device_available=check_device_available)


def is_recipe_key(key: str, valid: dict[str, Any]) -> bool:
    """A leaf of the recipe, or an ``env.<option>`` key (checked against the env when it is built)."""
    return key in valid or (key.startswith(ENV_SECTION + ".") and len(key) > len(ENV_SECTION) + 1)


def _env_value(key: str, v: Any) -> Any:
    if isinstance(v, list):
        v = tuple(v)
    if not (v is None or isinstance(v, (str, int, float, bool)) or (isinstance(v, tuple) and all(isinstance(x, (str, int, float, bool)) for x in v))):
        raise RecipeError(f"{key}={v!r}: env options are scalars or lists of scalars")
    return v


def _replace(obj: Any, flat: dict[str, Any], prefix: str = "") -> Any:
    changes: dict[str, Any] = {}
    if isinstance(obj, Recipe) and not prefix:
        env_keys = {k[len(ENV_SECTION) + 1:]: _env_value(k, v) for k, v in flat.items() if k.startswith(ENV_SECTION + ".")}
        if ENV_SECTION in flat:  # `env: {}` (an empty mapping flattens to nothing; a scalar is an error)
            raise RecipeError(f"{ENV_SECTION} must be a mapping of env options, e.g. env.obs=lidar")
        if env_keys:
            changes[ENV_SECTION] = tuple(sorted({**dict(obj.env), **env_keys}.items()))
        flat = {k: v for k, v in flat.items() if not k.startswith(ENV_SECTION + ".")}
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
        raise RecipeError(f"unknown recipe key '{key}'.{did_you_mean(key, list(valid))}")
    return valid[key][0]


# a YAML file whose aliases expand to more values than this is refused (an "alias bomb": a few lines of
# nested anchors that expand to billions of values); real recipe, sweep and space files hold a few hundred
MAX_YAML_NODES = 100_000


def check_yaml_tree(data: Any, where: str, error: type[Exception] = RecipeError) -> None:
    """Refuse a loaded YAML document that refers to itself (a recursive anchor) or expands too far.

    ``yaml.safe_load`` turns ``a: &x {b: *x}`` into a mapping that contains itself; walking it
    (flattening, comparing, printing) would recurse forever. ``where`` names the file in the message.
    """
    count = 0
    # iterative depth-first walk; ``path`` holds the ids of the containers from the root to the current one
    stack: list[tuple[Any, frozenset[int]]] = [(data, frozenset())]
    while stack:
        node, path = stack.pop()
        count += 1
        if count > MAX_YAML_NODES:
            raise error(f"{where} expands to more than {MAX_YAML_NODES:,} values through its YAML aliases (*name); "
                        "write the values out instead of nesting anchors")
        if isinstance(node, dict):
            children = [*node.keys(), *node.values()]
        elif isinstance(node, (list, tuple)):
            children = list(node)
        else:
            continue
        if id(node) in path:
            raise error(f"{where} has a recursive YAML anchor: an alias (*name) inside the anchored (&name) value "
                        "refers back to it; write the value out instead")
        inner = path | {id(node)}
        stack.extend((c, inner) for c in children)


def read_yaml_mapping(path: str | Path, what: str = "recipe file", error: type[Exception] = RecipeError,
                      expected: str = "a mapping of recipe keys", allow_empty: bool = True) -> dict[str, Any]:
    """``yaml.safe_load`` a file that must hold a mapping; every failure is one ``error`` naming the file.

    Besides YAML syntax and the top-level type this refuses recursive anchors and alias bombs
    (:func:`check_yaml_tree`) and documents nested too deeply for the parser.
    """
    path = Path(path)
    if not path.exists():
        raise error(f"{what} {path} does not exist")
    if path.is_dir():
        raise error(f"{what} {path} is a directory, not a YAML file")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise error(f"{what} {path} cannot be read as text: {e}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise error(f"{what} {path} is not valid YAML: {e}") from None
    except RecursionError:
        raise error(f"{what} {path} nests its values too deeply to be read; flatten it") from None
    if data is None and allow_empty:
        return {}
    if not isinstance(data, dict):
        raise error(f"{what} {path} must hold {expected}, not {type(data).__name__}")
    check_yaml_tree(data, f"{what} {path}", error)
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
    keys = list(la) + [k for k in lb if k not in la]  # env.* options may be set on one side only
    get = lambda d, k: d[k][0] if k in d else None  # noqa: E731
    return [(k, get(la, k), get(lb, k)) for k in keys if get(la, k) != get(lb, k) and k not in ("name", "description")]


# The range of every numeric leaf: ``key -> (range, note)``. A range is ``">= a"``, ``"> a"`` or an
# interval ``"in [a, b]"`` / ``"in (a, b)"`` / ``"in [a, b)"`` / ``"in (a, b]"``; the note (may be empty)
# says why, or what the boundary means. ``validate`` checks each and names the key, the value and the
# default as the fix. Keys missing here are only checked by the combination rules in ``validate``
# (``RANGE_BY_COMBINATION``); a test keeps every numeric leaf of the Recipe in one of the two.
RANGES: dict[str, tuple[str, str]] = {
    "rollout.num_envs": (">= 1", ""),
    "rollout.steps_per_env": (">= 1", ""),
    "rollout.gamma": ("in [0, 1]", ""),
    "objective.clip_eps": ("> 0", ""),
    "objective.kl_beta": ("> 0", "the adaptive beta only ever multiplies or divides it, so 0 would stay 0"),
    "objective.kl_target": ("> 0", ""),
    "objective.kl_beta_factor": ("> 1", "beta is multiplied by it when KL is too high and divided when too low"),
    "trust_region.target_kl": ("> 0", ""),
    "trust_region.threshold": ("> 0", "early stopping fires when KL > threshold x target_kl"),
    "trust_region.delta": ("> 0", ""),
    "trust_region.cg_iters": (">= 1", ""),
    "trust_region.cg_tol": (">= 0", "0 = always run all trust_region.cg_iters"),
    "trust_region.damping": (">= 0", "a negative damping makes the Fisher matrix indefinite"),
    "trust_region.fvp_subsample": (">= 1", "1 = every observation"),
    "trust_region.max_backtracks": (">= 1", ""),
    "trust_region.backtrack_ratio": ("in (0, 1)", ""),
    "trust_region.accept_kl_ratio": ("> 0", "a step is accepted when KL <= ratio x trust_region.delta"),
    "advantage.lam": ("in [0, 1]", ""),
    "advantage.rho_bar": ("> 0", ""),
    "advantage.c_bar": ("> 0", ""),
    "value.coef": (">= 0", "it weights the value loss in the joint loss; a negative one maximises the value error"),
    "value.clip_eps": ("> 0", ""),
    "value.huber_delta": ("> 0", ""),
    "value.lr": ("> 0", ""),
    "value.epochs": (">= 1", ""),
    "value.minibatches": (">= 1", ""),
    "update.epochs": (">= 1", ""),
    "update.minibatches": (">= 0", "0 = use update.minibatch_size"),
    "update.minibatch_size": (">= 0", ""),
    "code_level.obs_norm_clip": (">= 0", "0 = no clip"),
    "code_level.obs_norm_eps": ("> 0", ""),
    "code_level.obs_norm_std_floor": (">= 0", "0 = no floor"),
    "code_level.reward_clip": (">= 0", "0 = no clip"),
    "code_level.grad_clip": (">= 0", "0 = off"),
    "code_level.entropy_coef": (">= 0", "a negative one penalises exploration"),
    "code_level.bounds_loss_coef": (">= 0", "0 = off; a negative one pushes the mean out of the action box"),
    "code_level.bounds_loss_margin": (">= 0", ""),
    "noise.std_init": ("> 0", ""),
    "noise.std_final": ("> 0", ""),
    "lr.lr": ("> 0", ""),
    "lr.final": (">= 0", ""),
    "lr.kl_target": ("> 0", ""),
    "optimizer.eps": ("> 0", ""),
    "optimizer.momentum": ("in [0, 1)", "at 1 or more past gradients never fade"),
    "optimizer.alpha": ("in [0, 1)", "1 freezes RMSprop's squared-gradient average at 0"),
    "network.hidden_gain": (">= 0", ""),
    "network.policy_head_gain": (">= 0", ""),
    "network.value_head_gain": (">= 0", ""),
    "train.total_steps": (">= 1", ""),
    "train.eval_every": (">= 0", "0 = only at the end"),
    "train.eval_episodes": (">= 1", ""),
    "train.checkpoint_every": (">= 0", "0 = only at the end"),
    "train.checkpoint_minutes": (">= 0", "0 = no time-based checkpoints"),
    "train.torch_threads": (">= 1", ""),
    "imitation.entropy_coef": (">= 0", ""),
    "imitation.l2": (">= 0", ""),
    "imitation.lr": (">= 0", "0 = lr.lr"),
    "code_level.obs_norm_until": (">= 0", "0 = never stop updating"),
    "imitation.epochs": (">= 1", ""),
    "imitation.batch_size": (">= 1", ""),
    "imitation.val_fraction": ("in [0, 1)", "0 = no validation split (no early stopping)"),
    "imitation.patience": (">= 0", "0 = run all imitation.epochs"),
    "imitation.rounds": (">= 0", ""),
    "imitation.value_prefit": (">= 0", ""),
    "imitation.episodes_per_round": (">= 1", "a round is at least one whole episode per env"),
    "imitation.beta_p": ("in [0, 1]", ""),
    "imitation.beta_rounds": (">= 1", ""),
    "imitation.beta_value": ("in [0, 1]", "the probability that the expert acts"),
    "imitation.label_budget": (">= 0", "0 = unbounded"),
    "imitation.eval_episodes": (">= 1", ""),
    "multiagent.chunk_steps": (">= 1", ""),
    "multiagent.pool_prob": ("in [0, 1]", "the probability that a chunk is played against a frozen opponent"),
    "multiagent.pool_envs_fraction": ("in [0, 1)", "at 1 the side whose opponents are all frozen leaves its opponent no env to learn in"),
    "multiagent.pool_size": (">= 0", "0 = every member so far; M > 0 = the M newest members"),
    "multiagent.pool_pfsp_power": (">= 0", "0 = uniform draws; larger concentrates them on the members the learner loses to"),
    "multiagent.pool_anchor_prob": ("in [0, 1]", "the probability that a mixing episode is played against an anchor"),
    "multiagent.eval_episodes": (">= 0", "0 = no scripted-opponent yardstick"),
}
# numeric leaves checked only together with another key (finite, and the rule in ``validate``)
RANGE_BY_COMBINATION = ("noise.log_std_min", "noise.log_std_max")


def _in_range(v: float, spec: str) -> bool:
    if spec.startswith(">="):
        return v >= float(spec[2:])
    if spec.startswith(">"):
        return v > float(spec[1:])
    lo_s, hi_s = spec[3:].split(",")
    lo, hi = float(lo_s[1:]), float(hi_s.strip()[:-1])
    return (v >= lo if lo_s[0] == "[" else v > lo) and (v <= hi if hi_s.strip()[-1] == "]" else v < hi)


def _fmt(v: Any) -> str:
    return repr(v) if isinstance(v, str) else f"{v:g}" if isinstance(v, float) else str(v)


def _exp(x: float) -> str:
    try:
        return f"{math.exp(x):.3g}"
    except OverflowError:
        return "inf"


def check_device(device: str, available: bool = True) -> None:
    """``train.device`` must name a torch training device and (``available``) one this machine has.

    Raises RecipeError naming ``train.device`` and the fix.
    """
    if device == "cpu":
        return
    import torch

    try:
        d = torch.device(device)
    except (RuntimeError, ValueError, TypeError):
        raise RecipeError(f"train.device={device!r} is not a torch device; use train.device=cpu, or cuda / cuda:0 "
                          "on a machine with an NVIDIA GPU, or mps on Apple silicon") from None
    if d.type not in ("cpu", "cuda", "mps", "xpu"):
        raise RecipeError(f"train.device={device!r} cannot train a policy; use train.device=cpu, cuda or mps")
    if d.type == "cpu" or not available:
        return
    if d.type == "cuda":
        if not torch.cuda.is_available():
            raise RecipeError(f"train.device={device!r} is not available: this torch ({torch.__version__}) sees no CUDA GPU; "
                              "use train.device=cpu")
        n = torch.cuda.device_count()
        if d.index is not None and d.index >= n:
            raise RecipeError(f"train.device={device!r} is not available: {n} CUDA device(s) are visible "
                              f"(cuda:0 to cuda:{n - 1}); use train.device=cuda:0 or train.device=cpu")
        return
    if d.type == "mps":
        mps = getattr(torch.backends, "mps", None)
        if mps is None or not mps.is_available():
            raise RecipeError(f"train.device={device!r} is not available: MPS needs Apple silicon with a torch built "
                              "for it; use train.device=cpu")
        return
    if d.type == "xpu":
        xpu = getattr(torch, "xpu", None)
        if xpu is None or not xpu.is_available():
            raise RecipeError(f"train.device={device!r} is not available: this torch sees no Intel XPU; use train.device=cpu")


def validate(r: Recipe, check_device_available: bool = True) -> Recipe:
    """Value ranges and impossible combinations; raises RecipeError naming the key and the fix.

    ``check_device_available=False`` still checks that ``train.device`` names a training device but not
    that this machine has it (for code that only reads a recipe, e.g. to rebuild a policy on another device).
    """

    def need(cond: bool, msg: str) -> None:
        if not cond:
            raise RecipeError(msg)

    for key, (v, f) in leaves(r).items():
        choices = f.metadata.get("choices")
        if choices and isinstance(v, str):  # a recipe built directly, not through from_dict's coercion
            need(v in choices, f"{key}={v!r} is not valid; choose one of {', '.join(choices)}.")
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        example = f"; e.g. {key}={_example(f)} (the default)"
        need(math.isfinite(v), f"{key} must be a finite number (got {_fmt(v)}){example}")
        if key in RANGES:
            spec, note = RANGES[key]
            need(_in_range(v, spec), f"{key} must be {spec} (got {_fmt(v)}{'; ' + note if note else ''}){example}")
    from reciperl.io.logging import LOGGERS

    bad = [x for x in r.train.loggers if x not in LOGGERS]
    need(not bad, f"train.loggers={','.join(r.train.loggers)} names {', '.join(map(repr, bad))}; choose from {', '.join(LOGGERS)} "
                  "(metrics.csv is always written; train.loggers= with nothing after it logs the CSV only)")
    need(r.noise.log_std_min < r.noise.log_std_max,
         f"noise.log_std_min must be < noise.log_std_max (got {_fmt(r.noise.log_std_min)} and {_fmt(r.noise.log_std_max)})")
    # the model clamps the log std to [log_std_min, log_std_max] in every std mode
    stds = [("noise.std_init", r.noise.std_init)] + ([("noise.std_final", r.noise.std_final)] if r.noise.std_mode == "annealed" else [])
    for key, std in stds:
        need(r.noise.log_std_min <= math.log(std) <= r.noise.log_std_max,
             f"{key}={_fmt(std)} lies outside the std clamp [exp(noise.log_std_min), exp(noise.log_std_max)] = "
             f"[{_exp(r.noise.log_std_min)}, {_exp(r.noise.log_std_max)}], so the policy would use the clamp instead "
             f"(and a learned std gets no gradient there); choose {key} inside it or widen noise.log_std_min / "
             "noise.log_std_max")
    need(
        r.update.minibatches > 0 or r.update.minibatch_size > 0,
        "set update.minibatches > 0 or update.minibatch_size > 0",
    )
    batch = r.rollout.num_envs * r.rollout.steps_per_env
    if r.update.minibatches > 0:
        need(r.update.minibatches <= batch, f"update.minibatches={r.update.minibatches} exceeds the batch size {batch}")
    else:
        need(r.update.minibatch_size <= batch, f"update.minibatch_size={r.update.minibatch_size} exceeds the batch size {batch}")
    need(len(r.network.hidden) >= 1 and all(h > 0 for h in r.network.hidden), "network.hidden must list positive sizes, e.g. 64,64")
    cnn = (r.network.cnn_filters, r.network.cnn_kernels, r.network.cnn_strides)
    need(len({len(x) for x in cnn}) == 1 and len(cnn[0]) >= 1,
         "network.cnn_filters, network.cnn_kernels and network.cnn_strides need the same number (>= 1) of entries, one per layer")
    need(all(v > 0 for x in cnn for v in x), "network.cnn_filters, cnn_kernels and cnn_strides must be positive")
    # what an ingredient implies is read from its registry entry, never from its name
    region, schedule = TRUST_REGIONS[r.trust_region.kind], LR_SCHEDULES[r.lr.schedule]
    if region.step is not None:  # a full-batch step (NPG, TRPO) replaces the policy optimiser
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
    if schedule.kl_rule is not None:
        need(region.step is None, f"lr.schedule={r.lr.schedule} has no learning rate to adapt under a natural-gradient step; use lr.schedule=constant")
    if r.imitation.loss != "nll" and r.imitation.algorithm == "dagger":
        need(r.imitation.learner_actions == "deterministic",
             f"imitation.loss={r.imitation.loss} trains only the Gaussian's mean (its log std keeps its initial value), so "
             "sampled learner actions would carry that untrained noise into DAgger's rounds; set "
             "imitation.learner_actions=deterministic or imitation.loss=nll")
    if r.objective.kind == "vanilla":
        need(
            r.update.epochs == 1 and region.step is None and region.early_stop is None,
            "objective.kind=vanilla (REINFORCE / A2C) is only unbiased on fresh data: set update.epochs=1 and "
            "trust_region.kind=none, or use objective.kind=iwpg for several steps",
        )
    check_device(r.train.device, available=check_device_available)
    if r.multiagent.side_overrides:  # each side's learner recipe is a recipe too (validated without overrides: no recursion)
        from reciperl.recipe.side_overrides import parse_side_overrides, side_learner_recipe

        for side in parse_side_overrides(r.multiagent.side_overrides):
            side_learner_recipe(r, side, check_device_available)
    return r
