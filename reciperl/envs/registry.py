"""Environment ids -> VecEnv. Gymnasium ids go through the adapter; native batched envs register here."""

from __future__ import annotations

from typing import Any, Callable

import torch

from reciperl.envs.gym_adapter import GymVecEnv
from reciperl.envs.vector import VecEnv

#: native batched torch environments: id -> factory(num_envs, device, **options) -> VecEnv
NATIVE: dict[str, Callable[..., VecEnv]] = {}
#: id -> (a callable giving the constructor whose signature defines the id's options, options the id fixes)
NATIVE_OPTIONS: dict[str, tuple[Callable[[], Callable[..., Any]], frozenset[str]]] = {}


def register_native(env_id: str, factory: Callable[..., VecEnv], options: Callable[[], Callable[..., Any]] | None = None,
                    fixed: frozenset[str] | set[str] = frozenset()) -> None:
    """Register a batched torch env; ``options()`` returns the constructor its ``env.*`` options are checked against."""
    NATIVE[env_id] = factory
    if options is not None:
        NATIVE_OPTIONS[env_id] = (options, frozenset(fixed))


def env_kwargs(env_id: str, options: dict[str, Any] | None) -> dict[str, Any]:
    """A recipe's ``env:`` options for ``env_id`` as checked constructor kwargs (see :mod:`reciperl.envs.options`)."""
    from reciperl.envs.options import EnvOptionError, gym_target, resolve_options

    if not options:
        return {}
    if env_id in NATIVE:
        if env_id not in NATIVE_OPTIONS:
            raise EnvOptionError(f"{env_id} takes no env options (got {', '.join('env.' + k for k in options)})")
        target, fixed = NATIVE_OPTIONS[env_id]
        return resolve_options(target(), options, env_id, fixed)
    target = gym_target(env_id)
    return resolve_options(target, options, env_id) if target is not None else dict(options)


def make_vec_env(env_id: str, num_envs: int, device: str | torch.device = "cpu", options: dict[str, Any] | None = None) -> VecEnv:
    kwargs = env_kwargs(env_id, options)
    if env_id in NATIVE:
        return NATIVE[env_id](num_envs, torch.device(device), **kwargs)
    return GymVecEnv(env_id, num_envs, device=device, env_kwargs=kwargs)


def is_module_env_id(env_id: Any) -> bool:
    """Whether ``env_id`` is Gymnasium's ``module:EnvId`` form, which imports ``module`` when the env is made."""
    return isinstance(env_id, str) and ":" in env_id


def check_env_id_from_checkpoint(env_id: Any, path: Any) -> None:
    """Refuse a ``module:Env`` id read from a checkpoint (or any run file) before anything imports it.

    Gymnasium makes ``module:EnvId`` by importing ``module`` from ``sys.path``, whose first entry is the
    working directory: a crafted run whose checkpoint names ``evil:Env`` would run a file lying beside
    it as soon as it is evaluated, resumed or played. So loading a run never imports code its files
    name; a user who trusts the module passes the id (``--env`` / ``env=``) themselves.

    An id that is no registered env is refused as well, naming the fix: the run was trained on an env
    object or factory (``env=MyEnv()``), whose class name is all its files hold (Gymnasium's own error
    would suggest a similar-sounding registered id instead).
    """
    if is_module_env_id(env_id):
        from reciperl.envs.gym_adapter import EnvError

        module = env_id.split(":", 1)[0]
        raise EnvError(f"checkpoint {path} names the env {env_id!r}, which would import the module {module!r} from the "
                       f"working directory; a run's files never choose code to import: if you trust that module, pass the "
                       f"env yourself (--env {env_id} on eval/play, env= in Python)")
    if isinstance(env_id, str) and env_id and not is_known_env_id(env_id):  # "" / None: no id recorded, nothing to check
        from reciperl.envs.gym_adapter import EnvError

        example = f", e.g. env={env_id}()" if env_id.isidentifier() else ""
        raise EnvError(f"checkpoint {path} names the env {env_id!r}, which is no registered environment id: the run "
                       f"was trained on an env object or factory (env=...), which its files cannot make again; pass "
                       f"the env yourself: env= in Python (the same class or factory{example}), --env ID on "
                       f"eval/play where the env has a registered id")


def is_known_env_id(env_id: str) -> bool:
    """Whether ``env_id`` names an env this process can make: native, multi-agent, or in Gymnasium's registry."""
    import gymnasium as gym

    from reciperl.envs.multiagent import MULTIAGENT_ENVS

    return env_id in NATIVE or env_id in MULTIAGENT_ENVS or env_id in gym.registry


def _space_text(space: Any) -> str:
    """A space in a few words (``Box(3,)``, ``Discrete(2)``): the bounds would make the line unreadable."""
    import gymnasium as gym

    if isinstance(space, gym.spaces.Box):
        return f"Box{tuple(space.shape)}"
    key = space_key(space)
    return str(space) if key is None else _key_text(key)


def space_key(space: Any) -> tuple[Any, ...] | None:
    """What a policy's network depends on in a space: Box shape, Discrete n, MultiDiscrete nvec, MultiBinary
    shape (None: not comparable here)."""
    import gymnasium as gym

    if isinstance(space, gym.spaces.Discrete):
        return ("discrete", int(space.n))
    if isinstance(space, gym.spaces.MultiDiscrete):
        return ("multi_discrete", tuple(int(n) for n in space.nvec.reshape(-1)))
    if isinstance(space, gym.spaces.MultiBinary):
        return ("multi_binary", tuple(int(d) for d in space.shape))
    if isinstance(space, gym.spaces.Box):
        return ("box", tuple(space.shape))
    return None


def check_spaces_match(policy: Any, vec: VecEnv, path: Any, env_id: str | None = None) -> None:
    """Refuse an env whose observation or action space differs from the policy's, naming both spaces.

    Without it ``reciperl eval RUN --env Pendulum-v1`` on a CartPole run ends in a matrix-shape
    traceback from inside the network.
    """
    from reciperl.envs.gym_adapter import EnvError

    where = f"env {env_id}" if env_id else "the env"
    for what, mine, theirs in (("observation", policy.observation_space, vec.single_observation_space),
                               ("action", policy.action_space, vec.single_action_space)):
        a, b = space_key(mine), space_key(theirs)
        if a is not None and b is not None and a != b:
            raise EnvError(f"{where} does not fit the policy of {path}: its {what} space is {_space_text(theirs)}, "
                           f"the policy's is {_space_text(mine)}; evaluate on the env the run was trained on"
                           f"{' (' + str(policy.env_id) + ')' if getattr(policy, 'env_id', '') else ''}")

def check_resume_spaces(sd: dict[str, Any], runner: Any, path: Any, env_id: str) -> None:
    """Refuse to resume a checkpoint on an env (``reciperl resume --env``) whose spaces differ from the
    ones the run was trained on, in one line naming both, before the saved weights meet the new network.

    The saved spaces are the checkpoint's policy specs (``policy``, or each of ``agents``); a
    checkpoint without specs (format 1) is left to the state load, which refuses a mismatch too.
    """
    from reciperl.envs.gym_adapter import EnvError

    specs = {a: v.get("policy") for a, v in sd["agents"].items()} if isinstance(sd.get("agents"), dict) else {"agent": sd.get("policy")}
    for agent, spec in specs.items():
        learner = runner.learners.get(agent)
        if not isinstance(spec, dict) or learner is None:
            continue
        for what in ("observation", "action"):
            saved = _spec_key(spec.get(f"{what}_space"))
            mine = getattr(learner, f"{what}_space")
            b = space_key(mine)
            if saved is not None and b is not None and saved != b:
                side = f" ({agent})" if agent != "agent" else ""
                theirs = _key_text(saved)
                raise EnvError(f"env {env_id} does not fit the run of {path}{side}: its {what} space is {_space_text(mine)}, "
                               f"the checkpoint's is {theirs}; resume on the env the run was trained on ({sd.get('env_id')})")


def _key_text(key: tuple[Any, ...]) -> str:
    """A :func:`space_key` as :func:`_space_text` writes the space (``Box(3,)``, ``MultiDiscrete([3, 3])``)."""
    kind, value = key
    if kind == "box":
        return f"Box{value}"
    if kind == "multi_discrete":
        return f"MultiDiscrete({list(value)})"
    if kind == "multi_binary":
        return f"MultiBinary({value[0] if len(value) == 1 else list(value)})"
    return f"Discrete({value})"


def _spec_key(d: Any) -> tuple[Any, ...] | None:
    """:func:`space_key` of a space as a policy spec stores it (``{"type": "box", "shape"}`` /
    ``{"type": "discrete", "n"}`` / ``{"type": "multi_discrete", "nvec"}`` / ``{"type": "multi_binary",
    "shape"}``); None for anything else (the state load names a damaged spec)."""
    try:
        if d["type"] == "discrete":
            return ("discrete", int(d["n"]))
        if d["type"] == "multi_discrete":
            return ("multi_discrete", tuple(int(n) for n in d["nvec"]))
        if d["type"] == "multi_binary":
            return ("multi_binary", tuple(int(x) for x in d["shape"]))
        if d["type"] == "box":
            return ("box", tuple(int(x) for x in d["shape"]))
    except (KeyError, TypeError, ValueError):
        pass
    return None


# the native batched envs register themselves here: whoever can call make_vec_env sees them (this
# import comes last because reciperl.envs.native imports register_native from this module)
from reciperl.envs import native as _native  # noqa: E402,F401
