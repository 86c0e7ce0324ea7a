"""Env options: a recipe's ``env:`` section checked against the env's own constructor and config.

A recipe names env constructor options as dotted keys (``env.obs_spikes=6``, ``env.lidar_hits=...``),
so a preset can choose them and a sweep can vary them. The names come from the env itself: the
parameters of its constructor (``num_envs``, ``device`` and ``dtype`` excluded) and the fields of
any config dataclass it takes by default (``config: NavConfig = NavConfig()``): a field name
``env.num_spikes=10`` becomes ``config=replace(NavConfig(), num_spikes=10)``. An unknown name, a
value of the wrong type or an id-fixed option is one :class:`EnvOptionError` naming the nearest
valid options.

Some options name objects that live above the env layer: ``env.opponent=RUN`` (the combat views'
fixed other side) names a checkpoint, run or population, and loading one takes the self-play and
policy code, which an env must not import. Such an env takes the object itself (a policy) and hands
the string form to :func:`resolve_option_value`, which calls the resolver an upper layer put there
with :func:`register_option_resolver` (``reciperl.selfplay.opponent_spec`` registers ``opponent`` when
``reciperl`` is imported). So the user's string keeps working and the env layer imports nothing above it.
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
from typing import Any, Callable

_NOT_OPTIONS = frozenset({"self", "n", "num_envs", "device", "dtype", "render_mode"})


class EnvOptionError(ValueError):
    """An ``env.*`` recipe key the env does not take (or a value it cannot take)."""


#: turns an option's string value into the object the env takes: ``resolver(value, **context)``, the
#: context being what the env passes (the combat views: ``side=`` and ``env=``)
OptionResolver = Callable[..., Any]

#: option name -> its resolver (filled by upper layers, see :func:`register_option_resolver`)
_RESOLVERS: dict[str, OptionResolver] = {}


def register_option_resolver(option: str, resolver: OptionResolver | None) -> OptionResolver | None:
    """Make ``resolver`` turn string values of ``env.<option>`` into objects; returns the one it replaces.

    The hook by which a layer above the envs (self-play, policies) lends an env what it may not
    import: e.g. ``reciperl.selfplay.opponent_spec`` registers ``opponent`` so that the combat views
    accept ``env.opponent=RUN``. ``None`` removes the option's resolver (tests restore the old one so).
    """
    old = _RESOLVERS.get(option)
    if resolver is None:
        _RESOLVERS.pop(option, None)
    else:
        _RESOLVERS[option] = resolver
    return old


def resolve_option_value(option: str, value: str, **context: Any) -> Any:
    """The object the string ``value`` of ``env.<option>`` names, from the option's registered resolver.

    ``context`` goes to the resolver as keywords. With no resolver registered (``reciperl`` not
    imported, or the resolver removed) it is one :class:`EnvOptionError` saying how to get one.
    """
    resolver = _RESOLVERS.get(option)
    if resolver is None:
        raise EnvOptionError(f"env.{option}={value!r}: no resolver turns a string env.{option} into an object here; "
                             f"import reciperl (it registers them) or pass the object itself")
    return resolver(value, **context)


#: a range rule of :func:`check_ranges`: its text (as the error shows it) and the test a value must pass
_RULES: dict[str, Callable[[Any], bool]] = {
    "> 0": lambda v: v > 0,
    ">= 0": lambda v: v >= 0,
    ">= 1": lambda v: v >= 1,
    "in [0, 1]": lambda v: 0 <= v <= 1,
    "in (0, 180)": lambda v: 0 < v < 180,
}


def check_ranges(config: Any, rules: dict[str, str], intervals: tuple[str, ...] = (),
                 nonneg_intervals: tuple[str, ...] = ()) -> None:
    """Refuse an env config field outside its obvious range, in one line naming the ``env.*`` key and its default.

    Called by the configs' ``__post_init__``: a value such as ``env.num_spikes=-5`` otherwise reaches
    ``torch.zeros`` (a traceback deep inside the env) or, worse, runs (a negative radius, a zero
    length scale dividing a reward). ``rules`` maps a field to a rule of ``_RULES`` (``None`` values
    pass: they mean "off"); ``intervals`` are ``(lo, hi)`` fields that need ``lo <= hi``
    (``nonneg_intervals`` also ``lo >= 0``). Nothing is changed: a valid config is used as given.
    """
    cls = type(config).__name__
    defaults = {f.name: f.default for f in dataclasses.fields(config)}

    def refuse(name: str, need: str) -> None:
        what = need if need.startswith("a ") else f"a value {need}"
        raise ValueError(f"{cls}.{name} must be {need}, not {getattr(config, name)!r}: give env.{name} {what} "
                         f"(default {defaults.get(name)!r})")

    for name, rule in rules.items():
        v = getattr(config, name)
        if v is None or isinstance(v, bool) or not isinstance(v, (int, float)):
            continue  # types are checked where the options are coerced
        if not _RULES[rule](v):
            refuse(name, rule)
    for name in intervals + nonneg_intervals:
        v = getattr(config, name)
        try:
            lo, hi = v
        except (TypeError, ValueError):
            refuse(name, "a (low, high) pair")
        if not lo <= hi:
            refuse(name, "a (low, high) pair with low <= high")
        if name in nonneg_intervals and lo < 0:
            refuse(name, "a (low, high) pair with 0 <= low <= high")


def _parameters(target: Callable[..., Any]) -> tuple[dict[str, inspect.Parameter], bool]:
    fn = target.__init__ if isinstance(target, type) else target
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return {}, True
    params = {n: p for n, p in sig.parameters.items() if n not in _NOT_OPTIONS and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}
    var_kw = any(p.kind == p.VAR_KEYWORD for p in sig.parameters.values())
    return params, var_kw


def option_names(target: Callable[..., Any], fixed: frozenset[str] = frozenset()) -> list[str]:
    """Every option ``target`` takes: constructor parameters and the fields of its config dataclasses."""
    params, _ = _parameters(target)
    names = []
    for n, p in params.items():
        if n in fixed:
            continue
        if dataclasses.is_dataclass(p.default) and not isinstance(p.default, type):
            names += [f.name for f in dataclasses.fields(p.default)]
        else:
            names.append(n)
    return names


def _coerce(name: str, value: Any, like: Any, where: str) -> Any:
    """``value`` as the type of the default ``like`` (YAML and ``--set`` give str/int/float/bool/list)."""
    if like is None or value is None:
        return value
    try:
        if isinstance(like, bool):
            if isinstance(value, bool):
                return value
            raise TypeError
        if isinstance(like, int) and not isinstance(like, bool):
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise TypeError
            return int(value)
        if isinstance(like, float):
            if isinstance(value, bool):
                raise TypeError
            return float(value)
        if isinstance(like, str):
            if not isinstance(value, str):
                raise TypeError
            return value
        if isinstance(like, tuple):
            items = value if isinstance(value, (tuple, list)) else (value,)
            return tuple(_coerce(name, v, like[0], where) for v in items) if like else tuple(items)
    except (TypeError, ValueError):
        raise EnvOptionError(f"env.{name}={value!r}: {where} expects {type(like).__name__} (default {like!r})") from None
    return value


def resolve_options(target: Callable[..., Any], options: dict[str, Any], where: str,
                    fixed: frozenset[str] = frozenset()) -> dict[str, Any]:
    """Constructor kwargs for ``target`` from a recipe's flat ``env:`` options (config fields folded in)."""
    if not options:
        return {}
    params, var_kw = _parameters(target)
    configs = {n: p.default for n, p in params.items() if dataclasses.is_dataclass(p.default) and not isinstance(p.default, type)}
    kwargs: dict[str, Any] = {}
    fields: dict[str, dict[str, Any]] = {n: {} for n in configs}
    for k, v in options.items():
        if k in fixed:
            raise EnvOptionError(f"env.{k}: {where} fixes {k} by its id; choose the id with that {k} instead")
        if k in params and k not in configs:
            p = params[k]
            kwargs[k] = _coerce(k, v, p.default if p.default is not p.empty else None, where)
            continue
        owner = next((n for n, c in configs.items() if k in {f.name for f in dataclasses.fields(c)}), None)
        if owner is not None:
            fields[owner][k] = _coerce(k, v, getattr(configs[owner], k), where)
        elif var_kw:
            kwargs[k] = v
        else:
            valid = option_names(target, fixed)
            near = difflib.get_close_matches(k, valid, n=3, cutoff=0.5)
            hint = f" Did you mean: {', '.join(near)}?" if near else ""
            listed = ", ".join(valid) if len(valid) <= 15 else f"{len(valid)} in all, e.g. {', '.join(valid[:8])}"
            raise EnvOptionError(f"unknown env option 'env.{k}' for {where}.{hint} (its options: {listed or 'none'})")
    for n, fs in fields.items():
        if fs:
            kwargs[n] = dataclasses.replace(configs[n], **fs)
    return kwargs


def gym_target(env_id: str) -> Callable[..., Any] | None:
    """The constructor behind a Gymnasium id (to check options against), or None if it cannot be found."""
    import gymnasium as gym

    try:
        spec = gym.spec(env_id)
        entry = spec.entry_point
        return gym.envs.registration.load_env_creator(entry) if isinstance(entry, str) else entry
    except Exception:  # noqa: BLE001 - unknown ids are reported by make_vec_env with their own message
        return None


__all__ = ["EnvOptionError", "OptionResolver", "check_ranges", "gym_target", "option_names", "register_option_resolver",
           "resolve_option_value", "resolve_options"]
