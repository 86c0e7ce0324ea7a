"""What a resume changed: the recipe keys that may change mid-run, and ``<run>/history.json``.

A run may be continued with other values for the keys that only steer the optimisation from the
next iteration on (the learning rate and its schedule's end, PPO's clip, the entropy bonus, how often
it evaluates and checkpoints) and with a new step budget. Every other key either shapes the saved
state (network sizes, the env, ``rollout.num_envs``, the optimiser kind, ...) or changes what the
run is, so a resume refuses it rather than load a checkpoint into a state it does not fit.

Each kind of run has its own list (:data:`RESUMABLE`): a self-play run may change the learner keys
(applied to every side) and its scripted-opponent yardstick; an imitation run the learning rate and
how each round's fit runs (epochs, minibatch size, patience, penalties) and the label budget, but
not the validation episodes (the best round is chosen by comparing returns on the same episodes).

``history.json`` is a list, oldest first, of ``{"step", "iteration", "time", "changes": {key:
{"from", "to"}}}``; an entry is appended when the first checkpoint after the resume is written (the
checkpoint then holds the changed recipe), so the history never names a change no checkpoint has.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from reciperl.io.checkpoint import write_atomic
from reciperl.learn.callbacks import Callback

HISTORY_FILE = "history.json"

#: recipe keys ``reciperl resume RUN --set key=value`` may change in a policy-gradient run (the step budget is ``--steps``)
RESUMABLE_KEYS = ("lr.lr", "lr.final", "objective.clip_eps", "code_level.entropy_coef", "train.eval_every",
                  "train.eval_episodes", "train.checkpoint_every", "train.checkpoint_minutes")

#: the same for a self-play run: the learner keys (every side gets the new value) and the yardstick's episodes
SELFPLAY_RESUMABLE_KEYS = ("lr.lr", "lr.final", "objective.clip_eps", "code_level.entropy_coef",
                           "train.checkpoint_every", "train.checkpoint_minutes", "multiagent.eval_episodes")

#: the same for an imitation run: the fit's rate and settings, the label budget, the final evaluation
IMITATION_RESUMABLE_KEYS = ("lr.lr", "imitation.epochs", "imitation.batch_size", "imitation.patience",
                            "imitation.entropy_coef", "imitation.l2", "imitation.label_budget", "train.eval_episodes",
                            "train.checkpoint_minutes")

#: the keys a resume may change, by kind of run: ``policy_gradient`` (warm starts resume as one), ``selfplay``, ``imitation``
RESUMABLE: dict[str, tuple[str, ...]] = {"policy_gradient": RESUMABLE_KEYS, "selfplay": SELFPLAY_RESUMABLE_KEYS,
                                         "imitation": IMITATION_RESUMABLE_KEYS}

#: how the budget of each kind of run is extended on resume
_BUDGET = {"policy_gradient": "the step budget with --steps", "selfplay": "the step budget with --steps",
           "imitation": "the number of rounds with --rounds"}


def refused_keys(keys: list[str] | tuple[str, ...], kind: str = "policy_gradient") -> list[str]:
    """The keys of ``keys`` a resume of a ``kind`` run may not change."""
    return [k for k in keys if k not in RESUMABLE[kind]]


def refusal(keys: list[str], kind: str = "policy_gradient") -> str:
    """The one-line error for keys a resume may not change, naming them and the keys it may."""
    what = {"policy_gradient": "", "selfplay": " a self-play run", "imitation": " an imitation run"}[kind]
    new = {"policy_gradient": "train", "selfplay": "selfplay", "imitation": "imitate"}[kind]
    return (f"cannot change {', '.join(keys)} when resuming{what}: the checkpoint's state was built for the old value "
            f"(start a new run with `reciperl {new} ... --set` instead); a resume may change {', '.join(RESUMABLE[kind])}, "
            f"and {_BUDGET[kind]}")


def check_resume_recipe(saved: Any, new: Any, kind: str = "policy_gradient") -> list[str]:
    """The keys in which recipe ``new`` differs from ``saved``; a ValueError (:func:`refusal`) when a
    resume of a ``kind`` run may not change one of them. ``new=None``: the saved recipe, nothing changed."""
    from reciperl.recipe.overrides import diff

    if new is None:
        return []
    changed = [k for k, _, _ in diff(saved, new)]
    bad = refused_keys(changed, kind)
    if bad:
        raise ValueError(refusal(bad, kind))
    return changed


def set_resumed_lr(runner: Any, changed: list[str]) -> None:
    """After a resume that changed ``lr.lr``: set it on every restored optimiser (their saved param groups
    keep the old rate; linear schedules re-set it every iteration, constant ones never would)."""
    if "lr.lr" not in changed:
        return
    from reciperl.optim.schedules import set_lr

    for learner in runner.learners.values():
        inner = getattr(learner, "inner", learner)  # an imitation learner wraps its Learner
        if inner.state.optimizer is not None:
            set_lr(inner.state.optimizer, inner.recipe.lr.lr)


def history_path(run_dir: str | Path) -> Path:
    return Path(run_dir) / HISTORY_FILE


def read_history(run_dir: str | Path) -> list[dict[str, Any]]:
    """The run's history (empty when it was never resumed with a change)."""
    p = history_path(run_dir)
    if not p.exists():
        return []
    try:
        data = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{p} cannot be read ({e}); move it aside (mv {p} {p}.bad) to start a new history") from None
    if not isinstance(data, list):
        raise ValueError(f"{p} is not a run history (a JSON list); move it aside (mv {p} {p}.bad) to start a new history")
    return data


def append_history(run_dir: str | Path, step: int, iteration: int, changes: dict[str, dict[str, Any]]) -> Path:
    """Add one entry (atomically: a failed write leaves the previous history whole)."""
    entries = read_history(run_dir)
    entries.append({"step": int(step), "iteration": int(iteration),
                    "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "changes": changes})
    p = history_path(run_dir)
    write_atomic(p, (json.dumps(entries, indent=2, default=str) + "\n").encode(), what="run history")
    return p


class RecordResume(Callback):
    """Appends a resume's changes to ``<run>/history.json`` with the first checkpoint written after it.

    Not before: until a checkpoint holds the changed recipe, a crash would resume with the old one,
    and the history must not name a change no checkpoint has.
    """

    def __init__(self, run_dir: Any) -> None:
        self.run_dir = run_dir
        self.entry: tuple[int, int, dict[str, dict[str, Any]]] | None = None

    def on_checkpoint(self, runner: Any, path: Any) -> None:
        if self.entry is not None:
            step, iteration, changes = self.entry
            self.entry = None
            append_history(self.run_dir, step, iteration, changes)


__all__ = ["RecordResume", "HISTORY_FILE", "RESUMABLE", "RESUMABLE_KEYS", "SELFPLAY_RESUMABLE_KEYS", "IMITATION_RESUMABLE_KEYS",
           "append_history", "check_resume_recipe", "history_path", "read_history", "refusal", "refused_keys", "set_resumed_lr"]
