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
from reciperl.learn.callbacks import Callback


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


class RoundCollector:
    """One collection round behind the runner's learner protocol (see the module docstring).

    The :class:`~reciperl.learn.runner.Runner` drives it like any learner: :meth:`begin_rollout`
    hands it the round's reset seed, :meth:`act` labels the states and mixes who acts,
    :meth:`observe` counts finished episodes, :attr:`rollout_full` ends the round and
    :meth:`finish_rollout` returns the round's :class:`~reciperl.imitation.dataset.Dataset` (its
    :class:`RoundStats` in ``stats``). ``expert`` maps the expert's observation
    (``obs[:, expert_index]`` when given) to its actions; ``learner`` maps raw observations to the
    learner's actions (None only with β = 1: the learner is then not queried and ``learner_actions``
    repeats the expert's).
    """

    agent = "agent"

    def __init__(self, num_envs: int, device: torch.device | str, expert: Callable[[Tensor], Tensor],
                 learner: Callable[[Tensor], Tensor] | None, beta: float, episodes: int, generator: torch.Generator,
                 round_index: int = 0, seed: int = 0, expert_index: Tensor | None = None,
                 label_budget: int | None = None, max_steps: int = 1_000_000) -> None:
        if learner is None and beta < 1:
            raise ValueError("collect_round: β < 1 needs a learner")
        self.num_envs, self.device = num_envs, torch.device(device)
        self.expert, self.learner, self.beta, self.episodes = expert, learner, beta, episodes
        self.generator, self.round_index, self.seed = generator, round_index, seed
        self.expert_index, self.label_budget, self.max_steps = expert_index, label_budget, max_steps
        self.stats: RoundStats | None = None
        self.data: Dataset | None = None
        self._begin()

    def _begin(self) -> None:
        import time

        n, dev = self.num_envs, self.device
        self._t0 = time.perf_counter()
        self.counts = torch.zeros(n, dtype=torch.long, device=dev)
        self.episode = torch.arange(n, device=dev)
        self.next_id = n
        self.start = torch.ones(n, dtype=torch.bool, device=dev)
        self.env_index = torch.arange(n, device=dev)
        self.cols: dict[str, list[Tensor]] = {k: [] for k in ("obs", "expert_actions", "learner_actions", "expert_acted",
                                                              "episode_start", "episode", "env_index")}
        self.labels, self.steps, self.acted = 0, 0, torch.zeros((), dtype=torch.long, device=dev)
        self.returns: list[Tensor] = []
        self.budget_hit = self.label_budget is not None and self.label_budget <= 0  # nothing may be labelled

    # ------------------------------------------------------------------ the runner's protocol
    @property
    def batch_size(self) -> int:
        return self.labels

    @property
    def collected(self) -> int:
        return self.labels

    def planned_iterations(self, total_steps: int) -> int:
        return 1

    def begin_rollout(self) -> int:
        """The round starts from a reset with its own seed, in evaluation mode (whole episodes from the first step)."""
        self._begin()
        return self.seed

    @property
    def rollout_full(self) -> bool:
        return self.budget_hit or not bool((self.counts < self.episodes).any())

    @torch.no_grad()
    def act(self, obs: Tensor) -> Tensor:
        n = self.num_envs
        take = n if self.label_budget is None else min(n, self.label_budget - self.labels)  # the last step is cut
        x_exp = obs if self.expert_index is None else obs.index_select(-1, self.expert_index)
        a_exp = self.expert(x_exp)
        if self.beta >= 1 or self.learner is None:
            use = torch.ones(n, dtype=torch.bool, device=self.device)
            a_learn = a_exp
        else:
            a_learn = self.learner(obs)
            g = self.generator
            use = torch.zeros(n, dtype=torch.bool, device=self.device) if self.beta <= 0 else \
                torch.rand(n, generator=g, device=g.device).to(self.device) < self.beta
        a = torch.where(use.view(-1, *([1] * (a_exp.dim() - 1))), a_exp, a_learn.to(a_exp.dtype))
        row = (obs, a_exp, a_learn.to(a_exp.dtype), use, self.start, self.episode, self.env_index)
        for col, v in zip(self.cols.values(), row):  # kept on the env's device; one copy to the CPU at the end
            col.append(v if take == n else v[:take])
        self.labels += take
        self.acted = self.acted + use[:take].sum()  # a tensor: no host sync per step
        self.steps += 1
        return a

    def observe(self, rewards: Tensor, terminated: Tensor, truncated: Tensor, final_obs: Tensor | None = None,
                info: dict[str, Any] | None = None) -> None:
        done = terminated | truncated
        if bool(done.any()):
            self.counts += done.long()
            k = int(done.sum())
            self.episode = self.episode.clone()
            self.episode[done] = torch.arange(self.next_id, self.next_id + k, device=self.device)
            self.next_id += k
            self.returns.append(info["episode_return"][done].double().cpu())  # type: ignore[index]
        self.start = done
        if self.steps > self.max_steps:
            raise RuntimeError(f"collection did not finish {self.episodes} episodes per env within {self.max_steps} steps")
        if self.label_budget is not None and self.labels >= self.label_budget and bool((self.counts < self.episodes).any()):
            self.budget_hit = True

    def finish_rollout(self, last_obs: Tensor) -> Dataset:
        """The round's dataset (and :attr:`stats`)."""
        import time

        cat = {k: torch.cat(v).cpu() if v else torch.zeros(0) for k, v in self.cols.items()}
        m = int(cat["obs"].shape[0])
        self.data = Dataset(obs=cat["obs"].float(), expert_actions=cat["expert_actions"],
                            learner_actions=cat["learner_actions"], expert_acted=cat["expert_acted"].bool(),
                            episode_start=cat["episode_start"].bool(), episode=cat["episode"].long(),
                            env_index=cat["env_index"].long(), round=torch.full((m,), self.round_index, dtype=torch.long),
                            beta=torch.full((m,), float(self.beta)))
        rets = torch.cat(self.returns) if self.returns else torch.zeros(0, dtype=torch.float64)
        acted = int(self.acted)
        labels = self.labels
        self.stats = RoundStats(labels, self.steps, int(rets.numel()), acted / labels if labels else float("nan"),
                                float(rets.mean()) if rets.numel() else float("nan"), time.perf_counter() - self._t0,
                                self.budget_hit)
        return self.data

    def end_training(self) -> None:
        pass


class EpisodeProgress(Callback):
    """The episodes a :class:`RoundCollector` completed (each env's first ``episodes``), as progress."""

    def __init__(self, label: str, collector: RoundCollector) -> None:
        from reciperl.io.progress import ProgressDisplay

        self.collector = collector
        self.display = ProgressDisplay(f"{label} collect", collector.episodes * collector.num_envs, "episode")
        self.done = -1

    def on_step(self, runner: Any, step: Any) -> None:
        c = self.collector
        done = int(c.counts.clamp(max=c.episodes).sum())
        if done != self.done:  # a line only when an episode ended (and then every few seconds at most)
            self.done = done
            self.display.update(done, {"labels": f"{c.labels:,}"})

    def close(self) -> None:
        self.display.close()


@torch.no_grad()
def collect_round(env: Any, expert: Callable[[Tensor], Tensor], learner: Callable[[Tensor], Tensor] | None, beta: float,
                  episodes: int, generator: torch.Generator, round_index: int = 0, seed: int = 0,
                  expert_index: Tensor | None = None, label_budget: int | None = None,
                  max_steps: int = 1_000_000, progress: str | None = None) -> tuple[Dataset, RoundStats]:
    """One round on ``env`` (reset with ``seed``; evaluation mode: whole episodes from the first step),
    stepped by the :class:`~reciperl.learn.runner.Runner` (see :class:`RoundCollector`).

    ``progress``: a label (the env id) to show the episodes completed in the commands' progress
    display (:class:`~reciperl.io.progress.ProgressDisplay`); None shows nothing.
    """
    from reciperl.learn.runner import Runner

    collector = RoundCollector(env.num_envs, getattr(env, "device", "cpu"), expert, learner, beta, episodes, generator,
                               round_index, seed, expert_index, label_budget, max_steps)
    if hasattr(env, "evaluation"):
        env.evaluation = True  # whole episodes: no random episode starts
    callbacks = [EpisodeProgress(progress, collector)] if progress is not None else []
    runner = Runner(env, collector, total_steps=0, seed=seed, callbacks=callbacks)  # type: ignore[arg-type]
    data = runner.collect()
    for cb in callbacks:
        cb.close()
    assert collector.stats is not None
    return data, collector.stats  # type: ignore[return-value]


__all__ = ["EpisodeProgress", "RoundCollector", "RoundStats", "collect_round"]
