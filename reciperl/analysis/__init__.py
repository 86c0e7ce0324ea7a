"""Mutual-information estimators for the Information Plane of a policy network.

As used in "Analysis of the Information Plane for Deep Reinforcement Learning Using Proximal Policy
Optimization": MI between the observations X, each hidden layer h_i, the action logits Ŷ and
reference labels Y, measured on every minibatch.

* :func:`mi`, :func:`mi_pairs`, :func:`conditional_mi`, :func:`entropy`: the Kraskov–Stögbauer–
  Grassberger estimator ("Estimating mutual information", algorithm 1) and its relatives, in torch
  (optionally scipy's k-d tree for large N), with their own random generator.
* :func:`mi_mixed`, :func:`entropy_discrete`: continuous vs discrete label (Ross, "Mutual information
  between discrete and continuous data sets"); plain KSG is not meant for a label.
* :func:`bin_layer`, :func:`entropy_binned`, :func:`mi_binned`: the binning estimator of Shwartz-Ziv &
  Tishby ("Opening the Black Box of Deep Neural Networks via Information").
* :class:`MIEstimate`, :class:`BinnedEstimate`: the value with N, k, the saturation ceiling, a
  shuffle-test interval and flags, because each estimator has artefacts that a bare number hides.

* :class:`InformationPlaneRecorder` (a callback on every optimiser step), :class:`TestStage` (the
  Fibonacci-seed test episodes), :mod:`.infoplane` (``reciperl infoplane``), :mod:`.figures`.

Not to be confused with :mod:`reciperl.experiments.analysis` (study analyses of ingredient impact).
"""

from reciperl.analysis.binning import (
    BinnedEstimate,
    bin_layer,
    entropy_binned,
    mi_binned,
)
from reciperl.analysis.estimate import DegenerateInputWarning, MIEstimate
from reciperl.analysis.ksg import conditional_mi, entropy, mi, mi_pairs
from reciperl.analysis.mixed import entropy_discrete, mi_mixed
from reciperl.analysis.recorder import InformationPlaneRecorder, information_pairs
from reciperl.analysis.test_stage import TestStage, TestStageRecorder, fibonacci_seeds, probe_states

__all__ = [
    "InformationPlaneRecorder",
    "TestStage",
    "TestStageRecorder",
    "fibonacci_seeds",
    "information_pairs",
    "probe_states",
    "BinnedEstimate",
    "DegenerateInputWarning",
    "MIEstimate",
    "bin_layer",
    "conditional_mi",
    "entropy",
    "entropy_binned",
    "entropy_discrete",
    "mi",
    "mi_binned",
    "mi_mixed",
    "mi_pairs",
]
