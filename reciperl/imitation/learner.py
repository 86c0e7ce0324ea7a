"""Imitation as a learner: BC / DAgger / distillation behind the runner's act / observe / update protocol.

:class:`ImitationLearner` is a :class:`~reciperl.learn.learner.Learner` (the recipe's network,
normaliser, optimiser and generator) whose rollouts and update are supervised. One runner
iteration is one round ``i`` (Ross, Gordon & Bagnell 2011, algorithm 3.1)::

    begin_rollout   β_i ← 1 for round 0 (the expert alone), else the β schedule; reset with seed + 7919·i
    act / observe   π_i = β_i·π* + (1 − β_i)·π̂_i per step and env; every visited state labelled by π*
    finish_rollout  D ← D ∪ D_i                                                (the dataset aggregates)
    update          π̂_{i+1} ← fit on all of D with the Learner's optimiser (warm start or from scratch);
                    ``on_optimizer_step`` fires after every supervised step (``which="supervised"``)

The runner's step counter advances by the labels of each round, so metrics are plotted against
expert labels. A round stops once every env completed ``imitation.episodes_per_round`` whole
episodes, or when ``imitation.label_budget`` is spent (the last step is cut to the labels left).
Validation (the best round) is the run's callback (:mod:`reciperl.imitation.run`);
:meth:`ImitationLearner.end_training` makes the best round's weights the learner's.
"""

from __future__ import annotations

import copy
import time
from typing import Any, Callable

import torch
from torch import Tensor

from reciperl.imitation.beta import round_beta
from reciperl.imitation.collect import RoundCollector, RoundStats
from reciperl.imitation.dataset import Dataset
from reciperl.imitation.fit import FitResult, fit
from reciperl.learn.callbacks import Callback, CallbackList, as_callback_list
from reciperl.learn.learner import Learner, build_model
from reciperl.recipe.config import ImitationConfig


class ImitationLearner:
    """One policy learning from an expert's labels (see the module docstring).

    Args:
        learner: the recipe's :class:`~reciperl.learn.learner.Learner` (model, optimiser, generator).
        expert: maps the expert's observation to its actions (None only for BC from ``initial_dataset``).
        seed: the run's seed (round ``i`` resets its env with ``seed + 7919·i``; fresh weights use their own seeds).
        expert_index: the observation dimensions the expert reads (``imitation.expert_obs``), or None for all.
        initial_dataset: BC from a recorded dataset instead of collecting round 0.
        provenance: what the dataset records about its origin.
    """

    agent = "agent"

    def __init__(self, learner: Learner, expert: Callable[[Tensor], Tensor] | None, seed: int = 0,
                 expert_index: Tensor | None = None, initial_dataset: Dataset | None = None,
                 provenance: dict[str, Any] | None = None) -> None:
        self.inner = learner
        self.recipe = learner.recipe
        self.cfg: ImitationConfig = learner.recipe.imitation
        self.expert, self.seed, self.expert_index = expert, seed, expert_index
        self.initial_dataset = initial_dataset
        dist = learner.dist
        self.dataset = Dataset.empty(int(learner.observation_space.shape[0]), dist.action_shape, dist.discrete, provenance)
        self.round = 0  # the next round to run
        self.labels = 0
        self.history: list[dict[str, float]] = []
        self.best: dict[str, Any] | None = None  # {"round", "return", "model"}
        self.finished = False
        self.last_fit: FitResult | None = None
        self.round_stats: RoundStats | None = None
        self.beta = 1.0
        self._collector: RoundCollector | None = None
        self._recorded: Dataset | None = None  # round 0 of BC from a recording
        self._t_collected = 0.0

    # ------------------------------------------------------------------ the Learner's parts
    @property
    def model(self):  # noqa: ANN201 - the ActorCritic
        return self.inner.model

    def __getattr__(self, name: str) -> Any:
        # the Learner's parts (state, generator, dist, spaces, layout, image, device, num_envs, ...) under their names
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    @property
    def num_rounds(self) -> int:
        return 1 if self.cfg.algorithm == "bc" else self.cfg.rounds + 1

    def labels_left(self) -> int | None:
        return None if not self.cfg.label_budget else max(0, self.cfg.label_budget - self.labels)

    def learner_policy(self) -> Callable[[Tensor], Tensor]:
        """How the learner acts while collecting: its distribution's samples from its generator, or its mode."""
        m, g = self.model, self.inner.generator
        if self.cfg.learner_actions == "deterministic":
            return m.act_deterministic
        return lambda obs: m.dist.sample(m.dist_params(obs), g)

    def reinitialise(self, i: int) -> None:
        """Fresh weights for round ``i`` (warm_start off): drawn from their own seed, the run's RNGs untouched;
        the optimiser starts afresh (its moments cleared)."""
        L = self.inner
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed * 1_000_003 + i)
            fresh = build_model(self.recipe, L.observation_space, L.action_space, L.image, L.layout)
        with torch.no_grad():
            for p, q in zip(self.model.parameters(), fresh.parameters()):
                p.copy_(q.to(p.device))
        L.state.optimizer.state.clear()  # a new optimiser's state

    # ------------------------------------------------------------------ the runner's protocol
    @property
    def batch_size(self) -> int:
        return max(1, self.collected)

    @property
    def collected(self) -> int:
        return self.round_stats.labels if self.round_stats is not None else 0

    def planned_iterations(self, total_steps: int) -> int:
        """Rounds: ``imitation.rounds`` + 1 (BC: 1); none after the label budget is spent or the run finished."""
        if self.finished or self.labels_left() == 0:
            return self.round
        return self.num_rounds

    def apply_schedules(self, progress: float) -> float:
        st = self.inner.state
        return st.optimizer.param_groups[0]["lr"] if st.optimizer is not None else self.recipe.lr.lr

    def begin_rollout(self) -> int | None:
        i = self.round
        self.beta = 1.0 if self.cfg.algorithm == "bc" else round_beta(self.cfg, i)
        self._t0 = time.perf_counter()
        self._collector = self._recorded = None
        if i == 0 and self.initial_dataset is not None:
            self._recorded = self.initial_dataset
            return None  # nothing to collect: no reset
        learner = None if self.beta >= 1 else self.learner_policy()
        self._collector = RoundCollector(self.inner.num_envs, self.inner.device, self.expert, learner, self.beta,  # type: ignore[arg-type]
                                         self.cfg.episodes_per_round, self.inner.generator, round_index=i,
                                         seed=self.seed + 7919 * i, expert_index=self.expert_index,
                                         label_budget=self.labels_left())
        return self._collector.begin_rollout()

    @property
    def rollout_full(self) -> bool:
        return self._collector is None or self._collector.rollout_full

    def act(self, obs: Tensor) -> Tensor:
        return self._collector.act(obs)  # type: ignore[union-attr]

    def observe(self, rewards: Tensor, terminated: Tensor, truncated: Tensor, final_obs: Tensor | None = None,
                info: dict[str, Any] | None = None) -> None:
        self._collector.observe(rewards, terminated, truncated, final_obs, info)  # type: ignore[union-attr]

    def finish_rollout(self, last_obs: Tensor) -> Dataset:
        """The round's labelled states, aggregated into :attr:`dataset` (DAgger's D ← D ∪ D_i)."""
        if self._recorded is not None:
            data, left = self._recorded, self.labels_left()
            if left is not None:
                data = data.head(left)
            stats = RoundStats(len(data), 0, data.num_episodes, 1.0, float("nan"), 0.0,
                               left is not None and left < len(self._recorded))
        else:
            assert self._collector is not None
            data = self._collector.finish_rollout(last_obs)
            stats = self._collector.stats  # type: ignore[assignment]
        self.dataset = self.dataset.extend(data)
        self.labels += stats.labels
        self.round_stats = stats
        self._t_collected = time.perf_counter()
        return data

    def update(self, callbacks: CallbackList | list[Callback] | None = None) -> dict[str, float]:
        """Refit on the whole aggregate (from fresh weights when ``imitation.warm_start`` is off); the round's statistics."""
        cfg, i = self.cfg, self.round
        if i > 0 and not cfg.warm_start:
            self.reinitialise(i)
        d, dev = self.dataset, self.inner.device
        st = self.inner.state
        res = fit(self.model, st.policy_flat, st.optimizer, d.obs.to(dev), d.expert_actions.to(dev), d.episode.to(dev),
                  cfg, self.inner.generator, as_callback_list(callbacks), self)
        self.last_fit = res
        s = self.round_stats
        assert s is not None
        out = {"imitation/round": i, "imitation/beta": self.beta, "imitation/labels": self.labels,
               "imitation/dataset_size": len(d), "imitation/round_labels": s.labels,
               "imitation/expert_fraction": s.expert_fraction, "imitation/round_episodes": s.episodes,
               "imitation/collect_return": s.mean_return, "fit/epochs": res.epochs, "fit/best_epoch": res.best_epoch,
               "fit/train_loss": res.train_loss, "fit/val_loss": res.val_loss, "fit/samples_per_s": res.samples_per_s,
               "time/collect_s": self._t_collected - self._t0, "time/fit_s": time.perf_counter() - self._t_collected}
        if res.history and "val_accuracy" in res.history[-1]:
            out["fit/val_accuracy"] = max(h.get("val_accuracy", 0.0) for h in res.history)
        return out

    def end_round(self, row: dict[str, float], validation_return: float) -> None:
        """Keep the round if it validates best (a tie goes to the later round, trained on more data); count it."""
        if self.best is None or validation_return >= self.best["return"]:
            self.best = {"round": self.round, "return": validation_return,
                         "model": {k: v.detach().clone() for k, v in self.model.state_dict().items()}}
        self.history.append(row)
        self.round += 1

    def end_training(self) -> None:
        """The run's policy is its best round's."""
        self.finished = True
        if self.best is not None:
            from reciperl.io.checkpoint import load_weights

            load_weights(self.model, self.best["model"])

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """The Learner's state (model, optimiser, generator: it loads as a policy like any run's)."""
        return self.inner.state_dict()

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        self.inner.load_state_dict(sd)

    def imitation_state_dict(self, expert_name: str) -> dict[str, Any]:
        """Rounds, labels, history and the best round (the dataset itself is a file of the run)."""
        return {"expert": expert_name, "round": self.round, "labels": self.labels, "dataset_size": len(self.dataset),
                "history": [dict(h) for h in self.history], "best": copy.deepcopy(self.best), "finished": self.finished}

    def load_imitation_state_dict(self, im: dict[str, Any]) -> None:
        self.round, self.labels = int(im["round"]), int(im["labels"])
        self.history = [dict(h) for h in im["history"]]
        self.best = im["best"]
        self.finished = bool(im["finished"])


__all__ = ["ImitationLearner"]
