"""Deterministic evaluation: Gaussian mean / categorical argmax, frozen normaliser, fresh env copies.

:func:`evaluate_policy` is the one loop that plays evaluation episodes: the training loop's periodic
evaluations, ``reciperl eval``, the Information Plane's test stage (one seed per episode, the
Fibonacci numbers) and the random policy's score J_random of "What Matters In On-Policy
Reinforcement Learning? A Large-Scale Empirical Study" / "The Successful Ingredients of Policy
Gradient Algorithms" (:class:`RandomPolicy`, one seeded reset per episode) all run through it, so an
episode is counted, seeded and reset the same way wherever a score comes from.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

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


class RandomPolicy:
    """Uniform random actions from an action space, drawn by its own generator (never a global one).

    The baseline J_random of "The Successful Ingredients of Policy Gradient Algorithms": scores are
    reported relative to it. The space is copied, so the env's own space (which the env re-seeds at
    every reset) and this policy's stream stay apart: one stream, seeded once, across all episodes.
    Called on observations ``[N, ...]``, it returns ``N`` samples (drawn in copy order).
    """

    def __init__(self, action_space: gym.Space, seed: int | None = None) -> None:
        self.space = copy.deepcopy(action_space)
        self.space.seed(seed)

    def __call__(self, obs: Tensor) -> Tensor:
        return torch.as_tensor(np.stack([self.space.sample() for _ in range(obs.shape[0])]), device=obs.device)


def _seed_list(seed: int | Sequence[int], episodes: int, num_envs: int) -> list[int] | None:
    """The per-episode seeds (None for one int seed), checked against the episodes and the env copies."""
    if isinstance(seed, (int, np.integer)) or seed is None:
        return None
    seeds = list(seed)
    if len(seeds) != episodes:
        raise ValueError(f"evaluation needs one seed per episode: got {len(seeds)} seeds for {episodes} episodes")
    if num_envs not in (1, episodes):
        raise ValueError(f"one seed per episode needs one env copy per episode or a single copy, not {num_envs} copies "
                         f"for {episodes} episodes")
    return seeds


def _reported_mean(values: list[float]) -> float:
    """The mean over the episodes that reported a metric (NaN: an episode whose env did not, e.g. no
    ``is_success`` in its last info); NaN when none did."""
    got = [x for x in values if x == x]
    return float(np.mean(got)) if got else float("nan")


@torch.no_grad()
def evaluate_policy(model: ActorCritic | Any, env: VecEnv, episodes: int, seed: int | Sequence[int],
                    deterministic: bool = True, max_steps: int = 1_000_000) -> dict[str, Any]:
    """Run exactly ``episodes`` episodes spread over the env copies; returns ``eval.json`` fields.

    ``model`` is an :class:`ActorCritic`, a :class:`~reciperl.policies.TrainedPolicy`, or any
    :class:`~reciperl.policies.Policy` (a scripted controller, a :class:`RandomPolicy`, a callable
    ``obs [N, D] -> actions [N]``: its own actions).

    Each copy runs a fixed quota of episodes (as SB3's ``evaluate_policy`` does), so short episodes
    do not crowd out long ones and the estimate is unbiased. ``metrics`` holds the mean over the
    counted episodes of every ``info["episode_metrics"]`` entry the env reports (success rates,
    crash rates, reward terms), ``{}`` for an env without them. For the combat game (its outcome
    flags among them) ``outcomes`` maps each outcome name to its fraction of the episodes
    (:func:`outcome_fractions`); a time-out is ``draw_timeout`` whatever the training reward paid for it.

    ``seed`` is an int (``env.reset(seed=seed)``), or one seed per episode, for protocols that fix
    every episode's start (the Information Plane's test stage, the random score): with one env copy
    per episode the copies reset together by ``env.reset(seed=[...])`` (an env that takes a seed
    list: the CartPole twin, :class:`~reciperl.evaluate.seeded.SeedListGymVecEnv`) and each plays its
    episode; with a single copy the episodes run one after another, episode k from
    ``env.reset(seed=seed[k])``. Either way ``returns`` and the added ``lengths`` are in the order of
    the seeds.
    """
    if hasattr(model, "model") and hasattr(model.model, "act_deterministic"):
        model = model.model  # a TrainedPolicy: evaluate its actor-critic
    if not hasattr(model, "act_deterministic"):
        return evaluate_policy(_CallableActor(model), env, episodes, seed, True, max_steps)  # its own actions
    n = env.num_envs
    seeds = _seed_list(seed, episodes, n)
    sequential = seeds is not None and n == 1 and episodes > 1
    quota = np.array([episodes // n + (1 if i < episodes % n else 0) for i in range(n)])
    counts = np.zeros(n, dtype=int)
    returns: list[float] = []
    lengths: list[int] = []
    order: list[int] = []  # the episode index of each counted episode (its seed's position)
    metrics: dict[str, list[float]] = {}
    was_training = model.training
    model.eval()
    if hasattr(env, "evaluation"):
        env.evaluation = True  # whole episodes only: no training-time random episode starts
    if seeds is None:
        obs = env.reset(seed=seed)
    else:
        obs = env.reset(seed=seeds[0] if n == 1 else seeds)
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
                        order.append(int(counts[i]) if sequential else int(i))
                        for k, v in em.items():
                            metrics.setdefault(k, []).append(float(v[i]))
                        counts[i] += 1
                if sequential and 0 < counts[0] < quota[0] and d[0]:
                    obs = env.reset(seed=seeds[counts[0]])  # type: ignore[index]  # the next episode's seeded start
            steps += 1
            if steps > max_steps:
                raise RuntimeError(f"evaluation did not finish {episodes} episodes within {max_steps} steps")
    finally:
        torch.set_rng_state(rng_state)
        model.train(was_training)
    if seeds is not None:  # in the order of the seeds
        by = np.argsort(order, kind="stable")
        returns, lengths = [returns[j] for j in by], [lengths[j] for j in by]
        metrics = {k: [v[j] for j in by] for k, v in metrics.items()}
    out = {
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "mean_length": float(np.mean(lengths)),
        "episodes": len(returns),
        "deterministic": deterministic,
        "returns": returns,
        "metrics": {k: _reported_mean(v) for k, v in metrics.items()},
    }
    if seeds is not None:
        out["lengths"] = lengths
    outcomes = outcome_fractions(metrics)
    if outcomes is not None:
        out["outcomes"] = outcomes
    return out
