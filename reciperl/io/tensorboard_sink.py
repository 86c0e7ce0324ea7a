"""TensorBoard events of a run (``train.loggers`` entry ``tensorboard``, the default).

Scalars go under their public tags (:data:`reciperl.io.logging.PUBLIC_TAGS`: CleanRL's and
Stable-Baselines3's names), finished training episodes as CleanRL logs them
(``charts/episodic_return`` and ``charts/episodic_length`` at the env step each ended), and the
recipe once per run as hyperparameters: in the HParams tab (one session, its metrics the evaluation
and rolling-return tags) and as a text panel ``recipe`` holding the YAML ``reciperl recipe show``
prints. The events file lives in the run directory itself, so ``tensorboard --logdir runs`` lists
one run per directory.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from reciperl.io.logging import EPISODE_LENGTH_TAG, EPISODE_RETURN_TAG, public_tag, scalar_items

#: the tags the HParams tab shows beside each run's recipe
HPARAM_METRICS = (public_tag("eval/mean_return"), public_tag("charts/episodic_return"))


def hparam_value(v: Any) -> int | float | str | bool:
    """A recipe value as TensorBoard's HParams takes it (numbers, strings and booleans; lists and None as text)."""
    if isinstance(v, (bool, int, float, str)):
        return v
    return str(v)


def recipe_markdown(text: str) -> str:
    """The recipe YAML as a Markdown code block (TensorBoard's text panel renders Markdown)."""
    return "\n".join("    " + line for line in text.splitlines())


class TensorBoardSink:
    """A :class:`~reciperl.io.logging.Sink` writing TensorBoard events with ``torch.utils.tensorboard``."""

    def __init__(self, writer: Any) -> None:
        self.writer = writer

    @classmethod
    def open(cls, run_dir: str | Path) -> "TensorBoardSink | None":
        """A sink writing into ``run_dir``; None when tensorboard is not installed (a core dependency, but stay usable)."""
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            return None
        return cls(SummaryWriter(str(Path(run_dir))))

    def scalars(self, step: int, metrics: dict[str, float]) -> None:
        for tag, v in scalar_items(metrics):
            self.writer.add_scalar(tag, v, step)

    def episodes(self, rows: Sequence[tuple[int, float, float]]) -> None:
        for step, ret, length in rows:
            self.writer.add_scalar(EPISODE_RETURN_TAG, float(ret), int(step))
            self.writer.add_scalar(EPISODE_LENGTH_TAG, float(length), int(step))

    def hparams(self, flat: dict[str, Any], text: str) -> None:
        from torch.utils.tensorboard.summary import hparams

        # the summaries of SummaryWriter.add_hparams, written into this run's own events file: add_hparams
        # itself would open a second run (a timestamped sub-directory) for them
        exp, ssi, sei = hparams({k: hparam_value(v) for k, v in flat.items()}, {t: 0.0 for t in HPARAM_METRICS})
        fw = self.writer._get_file_writer()
        for summary in (exp, ssi, sei):
            fw.add_summary(summary)
        self.writer.add_text("recipe", recipe_markdown(text), 0)

    def flush(self) -> None:
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


__all__ = ["HPARAM_METRICS", "TensorBoardSink", "hparam_value", "recipe_markdown"]
