"""Imitation learning: behaviour cloning, DAgger and teacher-student distillation (``reciperl imitate``).

:mod:`.loss` (the imitation loss), :mod:`.fit` (supervised fitting with early stopping),
:mod:`.beta` (DAgger's β schedules), :mod:`.collect` (the β mixture over a batched env, every state
labelled), :mod:`.dataset` (labelled states on disk), :mod:`.run` (the run: rounds, checkpoints, logs).
"""

from reciperl.imitation.beta import beta_schedule, round_beta
from reciperl.imitation.collect import RoundStats, collect_round
from reciperl.imitation.dataset import Dataset, DatasetError, load_dataset
from reciperl.imitation.fit import FitResult, fit
from reciperl.imitation.loss import imitation_loss
from reciperl.imitation.run import ImitationRun, finish_imitation

__all__ = ["Dataset", "DatasetError", "FitResult", "ImitationRun", "RoundStats", "beta_schedule", "collect_round", "finish_imitation",
           "fit", "imitation_loss", "load_dataset", "round_beta"]
