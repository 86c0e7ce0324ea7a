"""Collection of labelled states: the DAgger mixture π_i = β_i·π* + (1 − β_i)·π̂_i over a batched env.

At every step and in every env a Bernoulli(β) draw from the run's own generator picks who acts,
the expert or the learner (β = 1: the expert alone, β = 0: the learner alone; no draw is made for
either, so those rounds consume no random numbers). *Every* visited state is labelled with the
expert's deterministic action, whoever acted (Ross, Gordon & Bagnell 2011, algorithm 3.1). The
learner's action is sampled from its distribution (the default: the states it visits are the ones
its stochastic policy reaches) or its mode (``imitation.learner_actions=deterministic``).

A round ends once every env has completed ``episodes`` whole episodes since the round's reset
(envs that finish early keep going, and their states are labelled too), or when the label budget
is spent: the last step is then cut to the labels left. One expert query per env and step (the
label), one batched learner forward per step; no per-env Python loop.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import torch
from torch import Tensor

from reciperl.imitation.dataset import Dataset


@dataclass
class RoundStats:
    """One collection round."""

    labels: int  #: states labelled (expert queries)
    steps: int  #: env steps (per env)
    episodes: int  #: episodes completed
    expert_fraction: float  #: fraction of the steps the expert acted
    mean_return: float  #: mean return of the completed episodes (nan if none)
    seconds: float  #: wall time
    budget_hit: bool  #: the label budget ended the round


@torch.no_grad()
def collect_round(env: Any, expert: Callable[[Tensor], Tensor], learner: Callable[[Tensor], Tensor] | None, beta: float,
                  episodes: int, generator: torch.Generator, round_index: int = 0, seed: int = 0,
                  expert_index: Tensor | None = None, label_budget: int | None = None,
                  max_steps: int = 1_000_000) -> tuple[Dataset, RoundStats]:
    """One round on ``env`` (reset with ``seed``; evaluation mode: whole episodes from the first step).

    ``expert`` maps the expert's observation (``obs[:, expert_index]`` when given) to its actions;
    ``learner`` maps raw observations to the learner's actions (None only with β = 1: the learner
    is then not queried and ``learner_actions`` repeats the expert's).
    """
    import time

    t0 = time.perf_counter()
    if learner is None and beta < 1:
        raise ValueError("collect_round: β < 1 needs a learner")
    n = env.num_envs
    dev = torch.device(getattr(env, "device", "cpu"))
    if hasattr(env, "evaluation"):
        env.evaluation = True  # whole episodes: no random episode starts
    obs = env.reset(seed=seed)
    counts = torch.zeros(n, dtype=torch.long, device=dev)
    episode = torch.arange(n, device=dev)
    next_id = n
    start = torch.ones(n, dtype=torch.bool, device=dev)
    env_index = torch.arange(n, device=dev)
    cols: dict[str, list[Tensor]] = {k: [] for k in ("obs", "expert_actions", "learner_actions", "expert_acted", "episode_start",
                                                     "episode", "env_index")}
    labels, steps, acted, returns = 0, 0, 0, []
    budget_hit = False
    while bool((counts < episodes).any()):
        take = n
        if label_budget is not None:
            left = label_budget - labels
            if left <= 0:
                budget_hit = True
                break
            take = min(n, left)
        x_exp = obs if expert_index is None else obs.index_select(-1, expert_index)
        a_exp = expert(x_exp)
        if beta >= 1 or learner is None:
            use = torch.ones(n, dtype=torch.bool, device=dev)
            a_learn = a_exp
        else:
            a_learn = learner(obs)
            use = torch.zeros(n, dtype=torch.bool, device=dev) if beta <= 0 else \
                torch.rand(n, generator=generator, device=generator.device).to(dev) < beta
        a = torch.where(use.view(-1, *([1] * (a_exp.dim() - 1))), a_exp, a_learn.to(a_exp.dtype))
        row = (obs, a_exp, a_learn.to(a_exp.dtype), use, start, episode, env_index)
        for col, v in zip(cols.values(), row):  # kept on the env's device; one copy to the CPU at the end
            col.append(v if take == n else v[:take])
        labels += take
        acted = acted + use[:take].sum()  # a tensor: no host sync per step
        steps += 1
        obs, _, term, trunc, info = env.step(a)
        done = term | trunc
        if bool(done.any()):
            counts += done.long()
            k = int(done.sum())
            episode = episode.clone()
            episode[done] = torch.arange(next_id, next_id + k, device=dev)
            next_id += k
            returns.append(info["episode_return"][done].double().cpu())
        start = done
        if steps > max_steps:
            raise RuntimeError(f"collection did not finish {episodes} episodes per env within {max_steps} steps")
        if label_budget is not None and labels >= label_budget and bool((counts < episodes).any()):
            budget_hit = True
            break
    cat = {k: torch.cat(v).cpu() if v else torch.zeros(0) for k, v in cols.items()}
    m = int(cat["obs"].shape[0])
    data = Dataset(obs=cat["obs"].float(), expert_actions=cat["expert_actions"], learner_actions=cat["learner_actions"],
                   expert_acted=cat["expert_acted"].bool(), episode_start=cat["episode_start"].bool(),
                   episode=cat["episode"].long(), env_index=cat["env_index"].long(),
                   round=torch.full((m,), round_index, dtype=torch.long), beta=torch.full((m,), float(beta)))
    rets = torch.cat(returns) if returns else torch.zeros(0, dtype=torch.float64)
    acted = int(acted)
    stats = RoundStats(labels, steps, int(rets.numel()), acted / labels if labels else float("nan"),
                       float(rets.mean()) if rets.numel() else float("nan"), time.perf_counter() - t0, budget_hit)
    return data, stats


__all__ = ["RoundStats", "collect_round"]
