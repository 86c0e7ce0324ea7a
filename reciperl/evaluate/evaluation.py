"""Deterministic evaluation: Gaussian mean / categorical argmax, frozen normaliser, fresh env copies."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from reciperl.envs.vector import VecEnv
from reciperl.nn.actor_critic import ActorCritic


#: the combat game's outcome flags in ``info["episode_metrics"]`` (``reciperl.envs.drones.combat``): from them
#: ``eval.json``'s ``outcomes``, one fraction per outcome of the game's ``OUTCOMES`` (its ``info["outcome"]`` codes)
_COMBAT_FLAGS = ("outcome/interception", "outcome/target_reached", "outcome/attacker_crash", "outcome/defender_crash",
                 "outcome/draw")


def outcome_fractions(per_episode: dict[str, list[float]]) -> dict[str, float] | None:
    """Fractions of the episodes that ended in each outcome of the combat game, or None for another env.

    ``per_episode``: each ``episode_metrics`` entry's values, one per counted episode. The env's crash
    flags are the crashes that counted, both drones' in a both-crash, and ``outcome/draw`` is a time-out
    or a both-crash; so a lone crash is its flag without the other's, and ``draw_timeout`` is a draw
    without a both-crash. Exactly one outcome per episode: the fractions sum to 1.
    """
    if not all(k in per_episode for k in _COMBAT_FLAGS):
        return None
    inter, reached, crash_a, crash_d, draw = (np.asarray(per_episode[k]) > 0.5 for k in _COMBAT_FLAGS)
    both = crash_a & crash_d
    named = {"draw_timeout": draw & ~both, "interception": inter, "target_reached": reached,
             "attacker_crash": crash_a & ~crash_d, "defender_crash": crash_d & ~crash_a, "both_crash": both}
    return {k: float(v.mean()) for k, v in named.items()}


class _CallableActor(torch.nn.Module):
    """Gives a plain policy callable the two methods evaluation uses."""

    def __init__(self, fn: Any) -> None:
        super().__init__()
        self.fn = fn

    def act_deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        return self.fn(obs)


@torch.no_grad()
def evaluate_policy(model: ActorCritic | Any, env: VecEnv, episodes: int, seed: int, deterministic: bool = True,
                    max_steps: int = 1_000_000) -> dict[str, Any]:
    """Run exactly ``episodes`` episodes spread over the env copies; returns ``eval.json`` fields.

    ``model`` is an :class:`ActorCritic`, a :class:`~reciperl.policies.TrainedPolicy`, or any
    :class:`~reciperl.policies.Policy` (a scripted controller: its own, deterministic, actions).

    Each copy runs a fixed quota of episodes (as SB3's ``evaluate_policy`` does), so short episodes
    do not crowd out long ones and the estimate is unbiased. ``metrics`` holds the mean over the
    counted episodes of every ``info["episode_metrics"]`` entry the env reports (success rates,
    crash rates, reward terms), ``{}`` for an env without them. For the combat game (its outcome
    flags among them) ``outcomes`` maps each outcome name to its fraction of the episodes
    (:func:`outcome_fractions`); a time-out is ``draw_timeout`` whatever the training reward paid for it.
    """
    if hasattr(model, "model") and hasattr(model.model, "act_deterministic"):
        model = model.model  # a TrainedPolicy: evaluate its actor-critic
    if not hasattr(model, "act_deterministic"):
        return evaluate_policy(_CallableActor(model), env, episodes, seed, True, max_steps)  # its own actions
    n = env.num_envs
    quota = np.array([episodes // n + (1 if i < episodes % n else 0) for i in range(n)])
    counts = np.zeros(n, dtype=int)
    returns: list[float] = []
    lengths: list[int] = []
    metrics: dict[str, list[float]] = {}
    was_training = model.training
    model.eval()
    if hasattr(env, "evaluation"):
        env.evaluation = True  # whole episodes only: no training-time random episode starts
    obs = env.reset(seed=seed)
    steps = 0
    # the global RNG is used for stochastic evaluation only; keep training's stream untouched
    rng_state = torch.get_rng_state()
    try:
        while (counts < quota).any():
            if deterministic:
                a = model.act_deterministic(obs)
            else:
                a = model.dist.sample(model.dist_params(obs))
            obs, _, _, _, info = env.step(a)
            if "done" in info:
                d = info["done"].cpu().numpy()
                er = info["episode_return"].cpu().numpy()
                el = info["episode_length"].cpu().numpy()
                em = {k: v.cpu().numpy() for k, v in info.get("episode_metrics", {}).items()}
                for i in np.flatnonzero(d):
                    if counts[i] < quota[i]:
                        returns.append(float(er[i]))
                        lengths.append(int(el[i]))
                        for k, v in em.items():
                            metrics.setdefault(k, []).append(float(v[i]))
                        counts[i] += 1
            steps += 1
            if steps > max_steps:
                raise RuntimeError(f"evaluation did not finish {episodes} episodes within {max_steps} steps")
    finally:
        torch.set_rng_state(rng_state)
        model.train(was_training)
    out = {
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "mean_length": float(np.mean(lengths)),
        "episodes": len(returns),
        "deterministic": deterministic,
        "returns": returns,
        "metrics": {k: float(np.mean(v)) for k, v in metrics.items()},
    }
    outcomes = outcome_fractions(metrics)
    if outcomes is not None:
        out["outcomes"] = outcomes
    return out
