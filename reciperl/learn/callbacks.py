"""Callbacks: small objects called at named moments of training.

A :class:`Callback` overrides any of the moments below; the rest are no-ops. They are passed as a
list to :func:`reciperl.train`, to :class:`~reciperl.learn.runner.Runner` or to
:meth:`~reciperl.learn.learner.Learner.update`. The moments, in the order one iteration meets them::

    on_training_start(runner)
    on_rollout_start(runner)
    on_step(runner, step)                 after every env step (obs, actions, rewards, dones, info), per learner
    on_rollout_end(runner, rollout)       the filled Rollout, values and bootstraps computed, per learner
    on_optimizer_step(event)              after every optimiser step of the update (see OptimizerStep)
    on_iteration_end(runner, stats)       stats of the iteration, evaluation included when it ran
    on_evaluation(runner, result)         each deterministic evaluation
    on_checkpoint(runner, path)           after a checkpoint is written
    on_training_end(runner)

The moment SB3 lacks is :meth:`Callback.on_optimizer_step`: it fires after each step of the policy
(or joint) optimiser, after each step of the separate value optimiser and after each
natural-gradient / TRPO step, with the minibatch, the model and that step's statistics as tensors
(never converted to floats on the fast path). A callback that sets ``wants_gradients = True`` also
gets the gradients as they were before clipping.

Every per-learner event names its learner: ``step.agent``, ``rollout.agent`` and ``event.agent``
are the learner's key in its runner (``"agent"`` in a single-agent run; ``"attacker"`` /
``"defender"`` in the combat self-play), so a callback can follow one side of a multi-agent run.

A callback that only observes leaves training bit for bit as it is without it (it must not draw
from the global RNG or change the tensors it is handed). A callback that raises stops training;
the runner then writes the checkpoint of the last completed iteration. As in Stable-Baselines3, an
``on_step`` or ``on_iteration_end`` that returns ``False`` stops training cleanly: the current
iteration completes (its update, its own callbacks), is checkpointed, ``on_training_end`` runs and
``learn`` returns (``stopped_early`` in its result); resuming continues from there bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Iterable

from torch import Tensor

if TYPE_CHECKING:  # pragma: no cover
    from reciperl.learn.runner import Runner
    from reciperl.learn.storage import Batch, Rollout
    from reciperl.nn.actor_critic import ActorCritic


@dataclass
class StepData:
    """What :meth:`Callback.on_step` receives: one env step of the rollout."""

    t: int  # index of the step within the rollout
    obs: Tensor  # the observations the actions were chosen on, [N, D]
    actions: Tensor  # the sampled actions (unclipped), [N, ...]
    rewards: Tensor  # the env's rewards (before reward scaling), [N]
    terminated: Tensor  # [N] bool
    truncated: Tensor  # [N] bool
    info: dict[str, Any]  # the env's info dict (``final_obs``, episode statistics on done steps)
    agent: str = "agent"  # the learner's key (multi-agent runs: the fields are that agent's rows)


@dataclass
class OptimizerStep:
    """What :meth:`Callback.on_optimizer_step` receives: one optimiser step of an update.

    ``which`` is ``"policy"`` (the policy optimiser; the joint loss when ``value.optimizer=joint``),
    ``"value"`` (the separate value optimiser) or ``"natural"`` (one natural-gradient / TRPO step).
    ``stats`` maps names (``policy``, ``value``, ``entropy``, ``approx_kl``, ``clipfrac``,
    ``grad_norm``, ...) to 0-d tensors of this step. ``gradients`` maps ``"policy"`` / ``"value"``
    to the flat gradient before clipping (only for callbacks with ``wants_gradients = True``).

    ``steps_per_epoch`` and ``epochs`` are the update's planned layout for this kind of step (how
    many minibatches one epoch holds, how many epochs run), as the loop that steps computes it, so a
    callback that aggregates per epoch (the Information Plane recorder) closes an epoch at its last
    step without re-deriving the minibatch indexing; an early stop (a KL limit, a validation
    patience) can end an update before them. None where the builder of the event does not say.
    """

    learner: Any  # the Learner whose model stepped
    model: "ActorCritic"
    minibatch: "Batch"
    which: str
    epoch: int
    index: int  # optimiser steps of this kind so far in this update (0-based)
    stats: dict[str, Tensor] = field(default_factory=dict)
    gradients: dict[str, Tensor] | None = None
    steps_per_epoch: int | None = None  # minibatches (optimiser steps) in one epoch of this update
    epochs: int | None = None  # epochs this update plans

    @property
    def agent(self) -> str:
        """The stepping learner's key in its runner (``"agent"`` for a single-agent run)."""
        return getattr(self.learner, "agent", "agent")


class Callback:
    """Base class: override the moments you need. ``wants_gradients`` asks for pre-clip gradients.

    A stateful callback (a recorder, a schedule, a population) sets ``state_key`` and overrides
    :meth:`state_dict` / :meth:`load_state_dict`: the runner stores that state in every checkpoint
    under ``callbacks[state_key]`` and hands it back on resume, so the callback continues where the
    interrupted run left it. A resumed run must be given every stateful callback it was started with.
    """

    wants_gradients: bool = False
    state_key: str | None = None

    def state_dict(self) -> dict[str, Any]:
        """The callback's state (tensors and plain containers only: checkpoints load with ``weights_only``)."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output."""

    def on_training_start(self, runner: "Runner") -> None:
        """Once, before the first iteration of :meth:`Runner.learn`."""

    def on_rollout_start(self, runner: "Runner") -> None:
        """Before the first env step of a rollout."""

    def on_step(self, runner: "Runner", step: StepData) -> bool | None:
        """After every env step. Returning ``False`` stops training at the end of this iteration."""

    def on_rollout_end(self, runner: "Runner", rollout: "Rollout") -> None:
        """After collection, with values and bootstrap values computed; before the estimator."""

    def on_optimizer_step(self, event: OptimizerStep) -> None:
        """After every optimiser step of the update."""

    def on_iteration_end(self, runner: "Runner", stats: dict[str, float]) -> bool | None:
        """After the update (and the evaluation, when one ran this iteration). Returning ``False`` stops
        training now: the iteration is complete and checkpointed, ``on_training_end`` follows."""

    def on_evaluation(self, runner: "Runner", result: dict[str, Any]) -> None:
        """After each deterministic evaluation."""

    def on_checkpoint(self, runner: "Runner", path: Any) -> None:
        """After a checkpoint file is written."""

    def on_training_end(self, runner: "Runner") -> None:
        """Once, after the last iteration (not after an interruption)."""


_MOMENTS = ("on_training_start", "on_rollout_start", "on_step", "on_rollout_end", "on_optimizer_step",
            "on_iteration_end", "on_evaluation", "on_checkpoint", "on_training_end")


class CallbackList:
    """Dispatches each moment to the callbacks that override it (the others cost nothing).

    ``has(moment)`` lets hot loops skip building the event for a moment no one listens to.
    """

    def __init__(self, callbacks: Iterable[Callback] = ()) -> None:
        self.callbacks: list[Callback] = []
        self._by_moment: dict[str, list[Any]] = {m: [] for m in _MOMENTS}
        for cb in callbacks:
            self.append(cb)

    def append(self, cb: Callback) -> None:
        if not isinstance(cb, Callback):
            raise TypeError(f"{cb!r} is not a reciperl.learn.callbacks.Callback; subclass it and override the moments you need")
        self.callbacks.append(cb)
        for m in _MOMENTS:
            if getattr(type(cb), m) is not getattr(Callback, m):
                self._by_moment[m].append(getattr(cb, m))

    def has(self, moment: str) -> bool:
        return bool(self._by_moment[moment])

    @property
    def wants_gradients(self) -> bool:
        return any(cb.wants_gradients for cb in self.callbacks if getattr(type(cb), "on_optimizer_step") is not Callback.on_optimizer_step)

    def __len__(self) -> int:
        return len(self.callbacks)

    def __iter__(self):  # noqa: ANN204
        return iter(self.callbacks)

    def on_training_start(self, runner: "Runner") -> None:
        for f in self._by_moment["on_training_start"]:
            f(runner)

    def on_rollout_start(self, runner: "Runner") -> None:
        for f in self._by_moment["on_rollout_start"]:
            f(runner)

    def on_step(self, runner: "Runner", step: StepData) -> bool:
        """``False`` when a callback returned ``False`` (asks to stop); every callback runs either way."""
        go = True
        for f in self._by_moment["on_step"]:
            if f(runner, step) is False:
                go = False
        return go

    def on_rollout_end(self, runner: "Runner", rollout: "Rollout") -> None:
        for f in self._by_moment["on_rollout_end"]:
            f(runner, rollout)

    def on_optimizer_step(self, event: OptimizerStep) -> None:
        for f in self._by_moment["on_optimizer_step"]:
            f(event)

    def on_iteration_end(self, runner: "Runner", stats: dict[str, float]) -> bool:
        """``False`` when a callback returned ``False`` (asks to stop); every callback runs either way."""
        go = True
        for f in self._by_moment["on_iteration_end"]:
            if f(runner, stats) is False:
                go = False
        return go

    def on_evaluation(self, runner: "Runner", result: dict[str, Any]) -> None:
        for f in self._by_moment["on_evaluation"]:
            f(runner, result)

    def on_checkpoint(self, runner: "Runner", path: Any) -> None:
        for f in self._by_moment["on_checkpoint"]:
            f(runner, path)

    def on_training_end(self, runner: "Runner") -> None:
        for f in self._by_moment["on_training_end"]:
            f(runner)


def callback_states(callbacks: Iterable[Callback]) -> dict[str, Any]:
    """``{state_key: state_dict()}`` of the stateful callbacks (see :class:`Callback`)."""
    out: dict[str, Any] = {}
    for cb in callbacks:
        key = getattr(cb, "state_key", None)
        if key is None:
            continue
        if key in out:
            raise ValueError(f"two callbacks share the state_key {key!r}; give each stateful callback its own")
        out[key] = cb.state_dict()
    return out


def load_callback_states(callbacks: Iterable[Callback], states: dict[str, Any]) -> None:
    """Hand each stateful callback its saved state; a saved state no callback claims is an error naming it."""
    by_key = {cb.state_key: cb for cb in callbacks if getattr(cb, "state_key", None) is not None}
    missing = [k for k in states if k not in by_key]
    if missing:
        raise ValueError(f"the checkpoint holds the state of the callback(s) {', '.join(sorted(missing))}, which this run "
                         "was not given; resume it with the callbacks it was started with (`reciperl resume RUN` restores "
                         "those of the runs the command line starts: the Information Plane recorder and the test stage)")
    for k, st in states.items():
        by_key[k].load_state_dict(st)


def as_callback_list(callbacks: "CallbackList | Iterable[Callback] | None") -> CallbackList:
    if isinstance(callbacks, CallbackList):
        return callbacks
    return CallbackList(callbacks or ())


__all__ = ["Callback", "CallbackList", "OptimizerStep", "StepData", "as_callback_list", "callback_states", "load_callback_states"]
