r"""The Information Plane recorder: MI between observations, every hidden layer, the action logits and
reference labels, after every optimiser step of any run.

The protocol of "Analysis of the Information Plane for Deep Reinforcement Learning Using Proximal
Policy Optimization": after each optimiser step, on that step's minibatch and without gradients,

* X = the minibatch's raw observations, h_1 … h_L = the output of every hidden layer of the actor
  (:meth:`~reciperl.nn.actor_critic.ActorCritic.actor_activations`), Ŷ = the actor head's output (the
  action logits; the mean for a Gaussian policy), Y = reference labels (by default the LQR
  controller's actions on CartPole, :class:`~reciperl.experts.lqr.CartPoleLQR`; or any policy given;
  the pairs with Y are skipped when there is none);
* the mutual information of every pair (a, b), a in [X, h_1 … h_L] and b later in
  [X, h_1 … h_L, Ŷ, Y] (with ``critic=True`` also the critic's layers c_1 … c_L and its value V);
* averaged over the minibatches of an update epoch: one row per epoch, together with the loss
  components (clipped surrogate, value, entropy), the gradient norms before clipping and the mean
  absolute weights of every layer of actor and critic.

Estimators (``estimator=``, ``zscore=``; every setting has a short name, ``estimator_name``, written
in each row, in :meth:`~InformationPlaneRecorder.meta` and in the figure titles):

* ``"ksg"`` (default, ``"ksg"``; z-scored ``"ksg-z"``): the paper's estimator, NPEET's ``mi``
  (Kraskov, Stögbauer & Grassberger 2004, "Estimating mutual information", algorithm 1) on every
  pair, the label included as a 0/1 variable: raw values, 1e-10 noise, max-norm, k = 3, bits.
* ``"mixed"`` (``"mixed"``, ``"mixed-z"``): KSG for every pair of continuous variables, and Ross's
  estimator (:func:`~reciperl.analysis.mixed.mi_mixed`) for the pairs with a discrete label Y, whose
  KSG estimate depends on the tie-breaking noise (see :mod:`reciperl.analysis.mixed`). The table says
  so (``label_estimator``).
* ``"binning"``: Shwartz-Ziv & Tishby 2017, "Opening the Black Box of Deep Neural Networks via
  Information": 30 edges on [−1, 1] for tanh layers, a fixed width 2/29 for unbounded variables
  (Ŷ, V), each distinct input its own symbol, plug-in entropies; ceiling log2 N.

``compare=["mixed-z", …]`` measures more settings on the same minibatches (and probe): their columns
carry the setting's name as a prefix (``mixed_z_mi_X_h1``), each with its own random generator so
that the primary numbers do not depend on what else is measured.

Every row carries N, k, the KSG saturation ceiling ψ(N) − ψ(k+1) (4.18 bits at N = 64, k = 3), the
label estimator's ceiling, and a shuffle-test null interval (5–95 % of 16 permutations) for every
pair, measured on the first minibatch of every update (it depends on the marginals only, which change
slowly; per epoch it would cost as much as the estimates themselves). Because 64 samples cap every KSG estimate at 4.18 bits, the same pairs are
also measured on a fixed probe set (by default 512 test-stage states, ceiling 7.19 bits, see
:func:`~reciperl.analysis.test_stage.probe_states`) once per update, at its last epoch, or every
``probe_every`` epochs. KSG costs O(N²) per pair: 2048 states take ~1 s per measurement on one CPU
core, so 2048 states after every epoch (490 epochs in 1e5 steps) would multiply the run's wall time.

Measuring never changes training: everything runs under ``torch.no_grad``, the estimators' noise
and permutations come from the recorder's own generator, no tensor handed in is modified, and the
reference labels are deterministic. Final weights are bit-identical to a run without the recorder
(tests/analysis/test_recorder.py checks it).

Cost: no estimator lives here. The numbers come from the library (:class:`~reciperl.analysis.mixed.
BatchMixed` over :class:`~reciperl.analysis.ksg.BatchKSG`, and :func:`~reciperl.analysis.binning.
binned_pairs`): after each optimiser step the recorder computes the variables (one forward pass of
the actor) and keeps them; at the epoch's end all its minibatches are measured in one stacked
operation (one z-scoring, noise draw and Chebyshev distance matrix per variable and minibatch, the
k-th neighbour of every pair of every minibatch in one selection), with the reference labels and the
gradient norms likewise computed for the whole epoch at once. On 64 samples the per-call overhead of
~20 array operations was the cost; stacking pays it once per epoch. The numbers are those of one
:func:`~reciperl.analysis.ksg.mi_pairs` / :func:`~reciperl.analysis.mixed.mi_mixed` call per
minibatch (benchmarks/infoplane_overhead.py measures a whole run).
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor, nn

from reciperl.io.checkpoint import write_atomic
from reciperl.analysis.binning import binned_pairs
from reciperl.analysis.estimate import SATURATION_FRACTION
from reciperl.analysis.ksg import _psi_table
from reciperl.analysis.mixed import BatchMixed
from reciperl.learn.callbacks import Callback, OptimizerStep

if TYPE_CHECKING:  # pragma: no cover
    from reciperl.analysis.test_stage import TestStageRecorder
    from reciperl.learn.runner import Runner
    from reciperl.learn.storage import Rollout
    from reciperl.nn.actor_critic import ActorCritic

F64 = torch.float64
LN2 = math.log(2.0)
ESTIMATORS = ("ksg", "mixed", "binning")
#: estimator settings by short name: the estimator, with "-z" for per-dimension z-scoring
ESTIMATOR_SPECS = ("ksg", "ksg-z", "mixed", "mixed-z", "binning")


def pair_key(a: str, b: str) -> str:
    """Column suffix of the pair (a, b): ``"X_h1"`` for I(X;h1)."""
    return f"{a}_{b}"


def information_pairs(hidden: int, label: bool = True, critic_hidden: int = 0) -> list[tuple[str, str]]:
    """The pairs (a, b): a in [X, h1 … hL], b later in [X, h1 … hL, Yhat, Y] (and the critic's
    [X, c1 … cL] against later [c1 … cL, V] when ``critic_hidden`` > 0)."""
    a_side = ["X"] + [f"h{i}" for i in range(1, hidden + 1)]
    b_side = a_side + ["Yhat"] + (["Y"] if label else [])
    pairs = [(a, b) for i, a in enumerate(a_side) for b in b_side[i + 1:]]
    if critic_hidden:
        ca = ["X"] + [f"c{i}" for i in range(1, critic_hidden + 1)]
        cb = ca + ["V"]
        pairs += [(a, b) for i, a in enumerate(ca) for b in cb[i + 1:]]
    return pairs


def ksg_ceiling_bits(n: int, k: int) -> float:
    """ψ(N) − ψ(k+1) in bits: the largest value KSG returns at this N and k."""
    t = _psi_table(n)
    return float(t[n] - t[k + 1]) / LN2


# ------------------------------------------------------------------------------------ estimators
def parse_estimator(spec: str) -> tuple[str, bool]:
    """``"ksg"`` → ("ksg", raw values); ``"mixed-z"`` → ("mixed", z-scored); ``"binning"``."""
    name, _, suffix = spec.partition("-")
    if name not in ESTIMATORS or suffix not in ("", "z") or (name == "binning" and suffix):
        raise ValueError(f"estimator must be one of {', '.join(ESTIMATOR_SPECS)}, got {spec!r}")
    return name, suffix == "z"


def estimator_label(estimator: str, zscore: bool) -> str:
    """The short name of an estimator setting, as in file columns and figure titles: ``"ksg"`` (the
    paper's), ``"ksg-z"``, ``"mixed"``, ``"mixed-z"``, ``"binning"``."""
    return estimator + ("-z" if zscore and estimator != "binning" else "")


def estimator_description(estimator: str, zscore: bool, k: int) -> str:
    """One line saying what an estimator setting computes."""
    scale = "per-dimension z-scored values" if zscore else "raw values"
    if estimator == "ksg":
        what = f"KSG (Kraskov et al. algorithm 1, as NPEET's mi) on every pair, {scale}, 1e-10 noise, max-norm, k={k}, bits"
    elif estimator == "mixed":
        what = (f"KSG on continuous pairs and Ross's estimator on the discrete label, {scale}, 1e-10 noise, "
                f"max-norm, k={k}, bits")
    else:
        return "binning (Shwartz-Ziv & Tishby): 30 edges on [-1, 1] for tanh layers, plug-in entropies, bits"
    return what + (" (the paper's estimator)" if estimator == "ksg" and not zscore else "")


class _Measure:
    """One estimator setting → MI of the recorder's pairs (bits, a ``(P,)`` array in pair order).

    A dispatcher only: the estimates come from :class:`~reciperl.analysis.mixed.BatchMixed` (KSG, and
    Ross's estimator for a discrete label) and :func:`~reciperl.analysis.binning.binned_pairs`.
    """

    def __init__(self, pairs: Sequence[tuple[str, str]], estimator: str, label_discrete: bool, k: int,
                 zscore: bool, noise: float, generator: torch.Generator) -> None:
        self.pairs, self.estimator, self.k, self.zscore, self.noise, self.gen = list(pairs), estimator, k, zscore, noise, generator
        # which pairs go to Ross's estimator: those with a discrete label, unless plain KSG is asked for
        self.label_pairs = [p for p in self.pairs if "Y" in p and label_discrete and estimator == "mixed"]
        self.label_as_variable = estimator != "mixed" or not label_discrete
        self.label = estimator_label(estimator, zscore)
        self._engine: BatchMixed | None = None

    def _with_label(self, v: dict[str, Tensor], labels: Tensor | None) -> dict[str, Tensor]:
        if self.label_as_variable and labels is not None and "Y" not in v:
            v = dict(v, Y=labels.to(F64).reshape(labels.shape[0], -1))  # the label as a variable like any other
        if self._engine is None and self.estimator != "binning":
            self._engine = BatchMixed(list(v), self.pairs, label=None if self.label_as_variable else "Y",
                                      k=self.k, base=2, zscore=self.zscore, noise=self.noise)
        return v

    def __call__(self, v: dict[str, Tensor], labels: Tensor | None, null: int = 0) -> dict[str, Any]:
        v = self._with_label(v, labels)
        if self.estimator == "binning":
            return binned_pairs(v, self.pairs, bounded={name for name in v if name[0] in "hc"})
        assert self._engine is not None
        return self._engine(v, labels, self.gen, null=null)

    def many(self, items: Sequence[tuple[dict[str, Tensor], Tensor | None]]) -> dict[str, Any]:
        """The minibatches of an epoch at once (no shuffle test): ``{"values": (S, P), "label_ceiling":
        (S,), "patterns": {name: [per batch]}}``, the numbers of S calls in order."""
        items = [(self._with_label(v, labels), labels) for v, labels in items]
        if self.estimator == "binning":
            rows = [binned_pairs(v, self.pairs, bounded={name for name in v if name[0] in "hc"}) for v, _ in items]
            patterns: dict[str, list[int]] = {}
            for r in rows:
                for name, c in r["patterns"].items():
                    patterns.setdefault(name, []).append(c)
            return {"values": np.stack([r["values"] for r in rows]), "label_ceiling": np.full(len(rows), np.nan),
                    "patterns": patterns}
        assert self._engine is not None
        return self._engine.many(items, self.gen)


# ----------------------------------------------------------------------------------- the recorder
def _linear_layers(model: "ActorCritic", critic: bool) -> list[tuple[str, nn.Linear]]:
    """(name, Linear) of the actor (``actor.0``, ``actor.1``, …, ``actor.head``) or the critic."""
    trunk = model.actor_trunk if not critic else model.critic_trunk
    head = model.actor_head if not critic else model.critic_head
    side = "critic" if critic else "actor"
    out = [] if trunk is None else [(f"{side}.{i}", m) for i, m in enumerate(m for m in trunk.modules() if isinstance(m, nn.Linear))]
    return out + [(f"{side}.head", head)]


class InformationPlaneRecorder(Callback):
    """Records the Information Plane of a run, one row per update epoch (see the module doc).

    Args:
        reference: labels Y: ``"auto"`` (the LQR controller on CartPole ids, none elsewhere), None, or
            a policy ``obs [B, D] -> actions [B]`` (integer actions are a discrete label).
        estimator: ``"ksg"`` (default: the paper's NPEET KSG on every pair), ``"mixed"`` (KSG, Ross
            for label pairs) or ``"binning"``.
        k: KSG neighbours (3 as in NPEET).
        zscore: z-score every dimension before KSG (default False: raw values, as NPEET; see
            :mod:`reciperl.analysis.ksg`).
        critic: also measure the critic's layers and value.
        null: permutations of the shuffle test, run on the first minibatch of every update (its
            interval goes into that update's first row; 0: none).
        probe: the probe set: a tensor of raw observations, a number of test-stage states drawn at
            training start (:func:`~reciperl.analysis.test_stage.probe_states`; CartPole ids or any
            Gymnasium id; for an env that is no Gymnasium id, that many observations of the first
            rollout), or None.
        probe_every: measure the probe every this many epochs (None: once per update, at its last epoch).
        test_stage: a :class:`~reciperl.analysis.test_stage.TestStageRecorder` whose last mean return
            goes into each row, and whose stage draws the probe.
        path: the CSV file, appended at the end of every iteration (None: keep rows in memory).
        seed: seed of the recorder's own generator (noise, permutations, the probe subsample).
        env_id: the env id when the recorder runs without a runner (``reference="auto"`` uses it).
        agent: the learner to record in a multi-agent run (e.g. ``"defender"`` of a self-play run);
            None records the one learner of a single-agent run.
        compare: more estimator settings measured on the same minibatches and probe, by short name
            (:data:`ESTIMATOR_SPECS`: ``"ksg"``, ``"ksg-z"``, ``"mixed"``, ``"mixed-z"``, ``"binning"``);
            their columns are prefixed with the name (``mixed_z_mi_X_h1``).
    """

    wants_gradients = True
    state_key = "infoplane"  # its state in checkpoints (see state_dict)

    def __init__(self, reference: Callable[[Tensor], Tensor] | str | None = "auto", estimator: str = "ksg",
                 k: int = 3, zscore: bool = False, critic: bool = False, null: int = 16,
                 probe: Tensor | int | None = 512, probe_every: int | None = None,
                 test_stage: "TestStageRecorder | None" = None, path: str | Path | None = None, seed: int = 0,
                 noise: float = 1e-10, env_id: str | None = None, agent: str | None = None,
                 compare: Sequence[str] = ()) -> None:
        if estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {', '.join(ESTIMATORS)}, got {estimator!r}")
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.reference_spec, self.estimator, self.k, self.zscore, self.critic = reference, estimator, k, zscore, critic
        self.compare = [parse_estimator(c) for c in compare]  # (estimator, zscore) measured beside the primary
        labels = [estimator_label(estimator, zscore)] + [estimator_label(e, z) for e, z in self.compare]
        if len(set(labels)) != len(labels):
            raise ValueError(f"compare repeats an estimator: {labels}; name each setting once")
        self.null, self.probe_spec, self.probe_every, self.test_stage = null, probe, probe_every, test_stage
        self.path = Path(path) if path is not None else None
        self.seed, self.noise, self.env_id, self.agent = seed, noise, env_id, agent
        self.generator = torch.Generator()
        self.generator.manual_seed(seed)
        self.reference: Callable[[Tensor], Tensor] | None = None
        self.reference_name = ""
        self.probe: Tensor | None = probe if isinstance(probe, Tensor) else None
        self.rows: list[dict[str, Any]] = []
        self.columns: list[str] | None = None
        self.seconds = 0.0  # time spent measuring (steps, probe, rows)
        self.steps_measured = 0
        self.probe_seconds = 0.0
        self._ready = False
        self._pending: list[dict[str, Any]] = []  # rows of the current iteration, written at its end
        self._acc: dict[str, Any] | None = None
        self._iteration = 0
        self._global_step: int | None = None
        self._global_epoch = 0
        self._pending_model: Any = None

    # ------------------------------------------------------------------ setup
    def on_training_start(self, runner: "Runner") -> None:
        self.env_id = self.env_id or runner.env_id
        self._iteration = runner.iteration
        if self.agent is not None and self.agent not in runner.learners:
            raise ValueError(f"InformationPlaneRecorder(agent={self.agent!r}): this run's learners are {', '.join(runner.learners)}")
        model = runner.learners[self.agent].model if self.agent is not None else runner.model
        self._setup(model)
        if isinstance(self.probe_spec, int) and self.probe is None and self.probe_spec > 0:
            self.probe = self._draw_probe(model, self.probe_spec)

    def _draw_probe(self, model: "ActorCritic", n: int) -> Tensor | None:
        """Test-stage states (the initial policy's and the reference's); None when the env id cannot
        run a test stage (a custom env factory): then the probe is drawn from the first rollout."""
        from reciperl.analysis.test_stage import TestStage, probe_states

        stage = self.test_stage.stage if self.test_stage is not None else None
        try:
            if stage is None:
                stage = TestStage(str(self.env_id))
            return probe_states(stage, n, model=model, reference=self.reference, seed=self.seed)
        except Exception:  # noqa: BLE001 - no Gymnasium id: fall back to the first rollout's observations
            return None

    def _setup(self, model: "ActorCritic") -> None:
        if self._ready:
            return
        self._ready = True
        spec = self.reference_spec
        if spec == "auto":
            from reciperl.analysis.test_stage import CARTPOLE_IDS

            if self.env_id in CARTPOLE_IDS and model.obs_dim == 4:
                from reciperl.experts.lqr import CartPoleLQR

                self.reference, self.reference_name = CartPoleLQR(), "lqr"
        elif isinstance(spec, str):
            from reciperl.experts import make_expert

            self.reference = make_expert(spec)
            self.reference_name = spec
        elif spec is not None:
            self.reference, self.reference_name = spec, getattr(spec, "name", type(spec).__name__)
        self.label_discrete = True
        if self.reference is not None:
            with torch.no_grad():
                y = self.reference(torch.zeros(2, model.obs_dim))
            self.label_discrete = not torch.is_floating_point(torch.as_tensor(y))
        self.hidden = len(model.actor_activations(torch.zeros(1, model.obs_dim)))
        self.critic_hidden = len(model.critic_activations(torch.zeros(1, model.obs_dim))) if self.critic else 0
        self.pairs = information_pairs(self.hidden, self.reference is not None, self.critic_hidden)
        self.measure = _Measure(self.pairs, self.estimator, self.label_discrete, self.k, self.zscore, self.noise, self.generator)
        self.label_estimator = self._label_estimator(self.measure)
        # the compared settings: their own generators, so the primary's numbers do not depend on them
        self.measures = [("", self.measure)] + [
            (estimator_label(e, z).replace("-", "_") + "_",
             _Measure(self.pairs, e, self.label_discrete, self.k, z, self.noise,
                      torch.Generator().manual_seed(self.seed + 1_000_003 * (j + 1))))
            for j, (e, z) in enumerate(self.compare)]
        # layers: names, and per flat parameter buffer its segments (one per parameter, in the
        # buffer's order, which is policy_parameters() / value_parameters()) and their layers
        self.layers = _linear_layers(model, False) + _linear_layers(model, True)
        owner = {id(p): i for i, (_, m) in enumerate(self.layers) for p in m.parameters()}
        extra = len(self.layers)
        self.grad_names = [name for name, _ in self.layers] + ["actor.log_std"]
        self._segments: dict[str, tuple[np.ndarray, np.ndarray, int]] = {}
        for which, params in (("policy", model.policy_parameters()), ("value", model.value_parameters())):
            params = [p for p in params if p.requires_grad]
            if params:
                sizes = np.array([p.numel() for p in params])
                starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
                self._segments[which] = (starts, np.array([owner.get(id(p), extra) for p in params]), int(sizes.sum()))

    def _label_estimator(self, m: _Measure) -> str:
        if self.reference is None:
            return ""
        return "binning" if m.estimator == "binning" else ("mixed" if m.label_pairs else "ksg")

    # ------------------------------------------------------------------ per iteration
    def on_rollout_end(self, runner: "Runner", rollout: "Rollout") -> None:
        if self.agent is not None and rollout.agent != self.agent:
            return
        self._global_step = runner.global_step
        n = self.probe_spec
        if self.probe is None and isinstance(n, int) and not isinstance(n, bool) and n > 0:
            obs = rollout.obs.reshape(-1, rollout.obs.shape[-1])
            idx = torch.randperm(obs.shape[0], generator=self.generator)[:n].sort().values
            self.probe = obs[idx].clone()

    def on_iteration_end(self, runner: "Runner", stats: dict[str, float]) -> None:
        self.flush()
        self._iteration = runner.iteration

    def on_training_end(self, runner: "Runner") -> None:
        self.flush()
        self.write_meta()

    # ------------------------------------------------------------------ per optimiser step
    def _labels(self, obs: Tensor) -> Tensor | None:
        if self.reference is None:
            return None
        y = torch.as_tensor(self.reference(obs))
        return y.reshape(obs.shape[0], -1) if torch.is_floating_point(y) else y.reshape(obs.shape[0], *y.shape[1:])

    def variables(self, model: "ActorCritic", obs: Tensor, labels: bool = True) -> tuple[dict[str, Tensor], Tensor | None]:
        """X, h1 … hL, Yhat (and c1 … cL, V), and the labels (None when ``labels`` is False), for raw
        observations ``obs``."""
        with torch.no_grad():
            hs = model.actor_activations(obs)
            v: dict[str, Tensor] = {"X": obs}
            for i, h in enumerate(hs, 1):
                v[f"h{i}"] = h
            v["Yhat"] = model.actor_head(hs[-1]) if hs else model.actor_head(obs)
            if self.critic:
                cs = model.critic_activations(obs)
                for i, c in enumerate(cs, 1):
                    v[f"c{i}"] = c
                v["V"] = model.critic_head(cs[-1] if cs else obs)
            y = self._labels(obs) if labels else None
        return v, y  # each estimator adds Y as a variable when it treats the label as one

    def on_optimizer_step(self, event: OptimizerStep) -> None:
        if self.agent is not None and event.agent != self.agent:
            return
        t0 = time.perf_counter()
        model = event.model
        self._setup(model)
        if event.which == "value":
            if self._acc is not None:
                self._finish_epoch(last_epoch=True)  # the policy epochs of this update are over
            self._value_step(event)
            self.seconds += time.perf_counter() - t0
            return
        acc = self._acc
        if acc is not None and (event.epoch != acc["epoch"] or event.index == 0):
            self._finish_epoch()  # an epoch that ended early (or an unknown length)
            acc = None
        if acc is None:
            acc = self._acc = self._new_acc(event)
        obs = event.minibatch.obs
        if event.which == "natural" and obs.shape[0] > 256:  # the whole batch: a subsample
            obs = obs[torch.randperm(obs.shape[0], generator=self.generator)[:256].sort().values]
        obs = obs.reshape(obs.shape[0], -1)
        if obs.shape[0] > self.k:
            # the shuffle-test null: on the first minibatch of each update (its cost is ~15 steps')
            null = self.null if acc["steps"] == 0 and event.epoch == 0 else 0
            # the labels of a deferred step are computed at the epoch's end, for all its steps at once
            # (they depend on the observations only: the reference is deterministic)
            v, labels = self.variables(model, obs, labels=bool(null))
            if null:
                for (_, measure), m in zip(self.measures, acc["m"]):  # every setting on the same minibatch
                    res = measure(v, labels, null=null)
                    m["mi"] = res["values"] if m["mi"] is None else m["mi"] + res["values"]
                    m["null"] = res["null"]
                    if "label_ceiling" in res:
                        m["label_ceiling"].append(res["label_ceiling"])
                    for name, c in res.get("patterns", {}).items():
                        m["patterns"].setdefault(name, []).append(c)
            else:
                # measured at the epoch's end, all minibatches in one stacked operation (the variables
                # are this step's: computed now, after this optimiser step, as the protocol says)
                acc["deferred"].append(v)
            acc["n"].append(obs.shape[0])
            acc["mi_steps"] += 1
        acc["steps"] += 1
        s = event.stats
        st = acc["stats"]
        for key in ("policy", "value", "entropy", "approx_kl", "clipfrac", "grad_norm"):
            if key in s:  # 0-d tensors of this step (detached by the updater); stacked once per epoch
                st[key].append(s[key]) if key in st else st.__setitem__(key, [s[key]])
        if event.gradients is not None:
            acc["grads"].append(event.gradients)  # fresh copies of this step's: normed at the epoch's end
        self.steps_measured += 1
        if acc["steps_per_epoch"] is not None and acc["steps"] >= acc["steps_per_epoch"]:
            self._finish_epoch()  # the epoch's last step: weights and probe are this epoch's
        self.seconds += time.perf_counter() - t0

    def _new_acc(self, event: OptimizerStep) -> dict[str, Any]:
        """A new epoch's accumulator, with the update's layout as the event states it.

        Policy, natural and supervised (imitation) steps carry the layout their update steps by, so
        an epoch's row closes at its last step (weights and probe of that epoch).
        """
        spe = epochs = None
        if event.which in ("policy", "natural", "supervised"):
            spe, epochs = event.steps_per_epoch, event.epochs
        return {"epoch": event.epoch, "steps": 0, "mi_steps": 0, "steps_per_epoch": spe, "epochs": epochs, "model": event.model,
                "m": [{"mi": None, "null": {}, "label_ceiling": [], "patterns": {}} for _ in self.measures], "n": [],
                "deferred": [],
                "stats": {}, "grads": []}

    def _grad_norms(self, grads: dict[str, Tensor]) -> np.ndarray:
        """Per-layer L2 norms of the flat gradients (copies handed to gradient-wanting callbacks)."""
        sq = np.zeros(len(self.grad_names))
        found = False
        for which, g in grads.items():  # shared with other callbacks: never modified
            seg = self._segments.get(which)
            if seg is not None and seg[2] == g.numel():
                a = g.detach().cpu().numpy()
                np.add.at(sq, seg[1], np.add.reduceat(a * a, seg[0], dtype=np.float64))
                found = True
        return np.sqrt(sq) if found else np.full(len(self.grad_names), math.nan)

    def _mean_grad_norms(self, steps: list[dict[str, Tensor]]) -> np.ndarray:
        """The mean over steps of :meth:`_grad_norms`, for all of an epoch's steps in one array operation."""
        sq = np.zeros((len(steps), len(self.grad_names)))
        found = np.zeros(len(steps), dtype=bool)
        for which, (starts, owner, size) in self._segments.items():
            rows = [i for i, g in enumerate(steps) if which in g and g[which].numel() == size]
            if not rows:
                continue
            a = np.stack([steps[i][which].detach().cpu().numpy() for i in rows])  # (S', size)
            per_segment = np.add.reduceat(a * a, starts, axis=1, dtype=np.float64)  # (S', segments)
            onehot = np.zeros((len(starts), len(self.grad_names)))
            onehot[np.arange(len(starts)), owner] = 1.0
            sq[rows] += per_segment @ onehot
            found[rows] = True
        norms = np.sqrt(sq)
        norms[~found] = math.nan
        return norms.mean(0)

    def _value_step(self, event: OptimizerStep) -> None:
        """A step of the separate value optimiser: its loss and critic gradients join the last row."""
        target = self._pending[-1] if self._pending else None
        if target is None:
            return
        vs = target.setdefault("_value_steps", [])
        g = self._grad_norms(event.gradients) if event.gradients is not None else None
        vs.append((float(event.stats["value"]) if "value" in event.stats else math.nan, g))

    # ------------------------------------------------------------------ rows
    def _finish_epoch(self, last_epoch: bool = False) -> None:
        acc, self._acc = self._acc, None
        if acc is None:
            return
        last_epoch = last_epoch or (acc["epochs"] is not None and acc["epoch"] >= acc["epochs"] - 1)
        t0 = time.perf_counter()
        self._drain(acc)
        model = acc["model"]
        steps = max(1, acc["mi_steps"])
        n = int(round(sum(acc["n"]) / len(acc["n"]))) if acc["n"] else 0
        row: dict[str, Any] = {
            "iteration": self._iteration, "epoch": acc["epoch"], "global_epoch": self._global_epoch,
            "global_step": self._global_step if self._global_step is not None else "",
            "optimizer_steps": acc["steps"], "N": n, "N_min": min(acc["n"]) if acc["n"] else 0, "k": self.k,
            "estimator": self.estimator, "label_estimator": self.label_estimator, "zscore": int(self.zscore),
            "estimator_name": self.measure.label,
        }
        for prefix, measure in self.measures:
            m = acc["m"][[p for p, _ in self.measures].index(prefix)]
            if prefix:
                row[f"{prefix}estimator_name"] = measure.label
            row[f"{prefix}ceiling"] = self._ceiling(n, measure.estimator)
            lc = m["label_ceiling"]
            row[f"{prefix}label_ceiling"] = float(sum(lc) / len(lc)) if lc else math.nan
            mi = (m["mi"] / steps).tolist() if m["mi"] is not None else [math.nan] * len(self.pairs)
            for (a, b), x in zip(self.pairs, mi):
                row[f"{prefix}mi_{pair_key(a, b)}"] = x
            for a, b in self.pairs:
                lo, hi = m["null"].get((a, b), (math.nan, math.nan))
                row[f"{prefix}null_lo_{pair_key(a, b)}"], row[f"{prefix}null_hi_{pair_key(a, b)}"] = lo, hi
            for name, cs in sorted(m["patterns"].items()):
                row[f"{prefix}patterns_{name}"] = sum(cs) / len(cs)
        for key, col in (("policy", "loss_policy"), ("value", "loss_value"), ("entropy", "entropy"),
                         ("approx_kl", "approx_kl"), ("clipfrac", "clipfrac"), ("grad_norm", "grad_norm")):
            xs = acc["stats"].get(key)
            row[col] = float(torch.stack([x.detach().reshape(()).to(F64) for x in xs]).mean()) if xs else math.nan
        g = self._mean_grad_norms(acc["grads"]).tolist() if acc["grads"] else [math.nan] * len(self.grad_names)
        for name, x in zip(self.grad_names, g):
            if name == "actor.log_std" and not isinstance(getattr(model, "log_std", None), nn.Parameter):
                continue
            row[f"grad_{name}"] = x
        with torch.no_grad():
            for name, m in self.layers:
                row[f"weight_{name}"] = float(m.weight.abs().mean())
        self._pending_model = model
        self._probe_columns(row, model, last_epoch)
        ts = self.test_stage.last if self.test_stage is not None else None
        row["test_return"] = ts.mean_return if ts is not None else math.nan
        row["recorder_s"] = self.seconds + (time.perf_counter() - t0)  # cumulative, approximately
        self._pending.append(row)
        self._global_epoch += 1

    def _drain(self, acc: dict[str, Any]) -> None:
        """Measure the epoch's deferred minibatches (every estimator setting) into its accumulators."""
        vs, acc["deferred"] = acc["deferred"], []
        if not vs:
            return
        if self.reference is not None:
            with torch.no_grad():
                labels = self._labels(torch.cat([v["X"] for v in vs]))
            assert labels is not None
            items = list(zip(vs, labels.split([v["X"].shape[0] for v in vs])))
        else:
            items = [(v, None) for v in vs]
        for (_, measure), m in zip(self.measures, acc["m"]):
            res = measure.many(items)
            total = res["values"].sum(0)
            m["mi"] = total if m["mi"] is None else m["mi"] + total
            m["label_ceiling"].extend(float(c) for c in res["label_ceiling"] if math.isfinite(c))
            for name, cs in res.get("patterns", {}).items():
                m["patterns"].setdefault(name, []).extend(cs)

    def _ceiling(self, n: int, estimator: str | None = None) -> float:
        if n <= self.k:
            return math.nan
        return math.log2(n) if (estimator or self.estimator) == "binning" else ksg_ceiling_bits(n, self.k)

    def _probe_columns(self, row: dict[str, Any], model: "ActorCritic", last_epoch: bool) -> None:
        probe, every = self.probe, self.probe_every
        due = probe is not None and (last_epoch if every is None else (self._global_epoch + 1) % every == 0)
        row["probe_N"] = int(probe.shape[0]) if probe is not None else 0
        for prefix, measure in self.measures:
            row[f"{prefix}probe_ceiling"] = self._ceiling(int(probe.shape[0]), measure.estimator) if probe is not None else math.nan
            row[f"{prefix}probe_label_ceiling"] = math.nan
            for a, b in self.pairs:
                row[f"{prefix}probe_mi_{pair_key(a, b)}"] = math.nan
        if due:
            self._measure_probe(row, model)

    def _measure_probe(self, row: dict[str, Any], model: "ActorCritic") -> None:
        assert self.probe is not None
        t0 = time.perf_counter()
        v, labels = self.variables(model, self.probe)
        for prefix, measure in self.measures:
            res = measure(v, labels, null=0)
            row[f"{prefix}probe_label_ceiling"] = float(res.get("label_ceiling", math.nan))
            for (a, b), x in zip(self.pairs, res["values"].tolist()):
                row[f"{prefix}probe_mi_{pair_key(a, b)}"] = x
        row["_probed"] = True
        self.probe_seconds += time.perf_counter() - t0

    def flush(self) -> None:
        """Close the epoch in progress and write the rows of this iteration (to the CSV, when set)."""
        t0 = time.perf_counter()
        try:
            self._flush()
        finally:
            self.seconds += time.perf_counter() - t0

    def _flush(self) -> None:
        if self._acc is not None:
            self._finish_epoch(last_epoch=True)  # the update ended (early, or of unknown length)
        if self._pending and self.probe is not None and self.probe_every is None \
                and not any(r.get("_probed") for r in self._pending):
            last = self._pending[-1]  # an update stopped early after a complete epoch: probe its last row
            self._measure_probe(last, self._pending_model)
        for row in self._pending:
            row.pop("_probed", None)
            vs = row.pop("_value_steps", None)
            if vs:  # a separate value optimiser ran after the policy epochs of this update
                row["loss_value"] = sum(x for x, _ in vs) / len(vs)
                gs = [g for _, g in vs if g is not None]
                if gs:
                    mean = np.mean(gs, 0).tolist()
                    for name, x in zip(self.grad_names, mean):
                        if name.startswith("critic"):
                            row[f"grad_{name}"] = x
        if self._pending:
            self.rows.extend(self._pending)
            if self.path is not None:
                self._write(self._pending)
            self._pending = []

    def _write(self, rows: list[dict[str, Any]]) -> None:
        assert self.path is not None
        if self.columns is None:
            self.columns = list(rows[0].keys())
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path, "w", newline="") as f:
                csv.writer(f).writerow(self.columns)
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore", restval="")
            for r in rows:
                w.writerow({c: _fmt(r.get(c, "")) for c in self.columns})

    # ------------------------------------------------------------------ checkpoints (the callback-state protocol)
    def state_dict(self) -> dict[str, Any]:
        """What a resumed run needs to go on exactly as an uninterrupted one: the generator, the probe
        set, the epoch counter, the rows so far (their count when a CSV holds them), and the options
        (``config``: how ``reciperl resume`` rebuilds the recorder; ``reference`` None there when it was
        a Python object, which only its caller can pass again).

        It first closes the iteration's rows (:meth:`flush`), as the recorder's own ``on_iteration_end``
        would next, with the same weights: the runner checkpoints an iteration before the user's
        callbacks see its end, and the checkpoint must count that iteration's rows.
        """
        self.flush()
        ref = self.reference_spec
        config = {"reference": ref if ref is None or isinstance(ref, str) else None,
                  "reference_object": not (ref is None or isinstance(ref, str)), "estimator": self.estimator,
                  "k": self.k, "zscore": self.zscore, "critic": self.critic, "null": self.null,
                  "probe": self.probe_spec if isinstance(self.probe_spec, int) else None, "probe_every": self.probe_every,
                  "path": self.path.name if self.path is not None else None, "seed": self.seed, "noise": self.noise,
                  "env_id": self.env_id, "agent": self.agent}
        return {"config": config, "generator": self.generator.get_state(),
                "probe": self.probe.clone() if self.probe is not None else None, "global_epoch": self._global_epoch,
                "rows_written": len(self.rows), "columns": list(self.columns) if self.columns is not None else None,
                "rows": [dict(r) for r in self.rows] if self.path is None else None,
                "seconds": self.seconds, "probe_seconds": self.probe_seconds, "steps_measured": self.steps_measured}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`; with a CSV, the file is cut back to the rows the checkpoint counts
        (an interrupted run may have written later ones) and they are read back as :attr:`rows`."""
        self.generator.set_state(state["generator"])
        self.probe = state["probe"]
        self._global_epoch = int(state["global_epoch"])
        self.seconds, self.probe_seconds = float(state["seconds"]), float(state["probe_seconds"])
        self.steps_measured = int(state["steps_measured"])
        self.columns = list(state["columns"]) if state["columns"] is not None else None
        self._pending, self._acc = [], None
        n = int(state["rows_written"])
        if state.get("rows") is not None:
            self.rows = [dict(r) for r in state["rows"]][:n]
        elif self.path is not None and self.columns is not None:
            self.rows = _resume_csv(self.path, self.columns, n)
        else:
            self.rows = []

    def to_csv(self, path: str | Path) -> Path:
        """Write every row recorded so far to ``path``."""
        self.flush()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        cols = list(self.rows[0].keys()) if self.rows else []
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore", restval="")
            w.writeheader()
            for r in self.rows:
                w.writerow({c: _fmt(r.get(c, "")) for c in cols})
        return path

    def meta(self) -> dict[str, Any]:
        """What the table's columns mean: pairs, estimators (the primary and the compared ones, with
        their column prefixes), N, k, ceilings, probe, cost."""
        pairs = getattr(self, "pairs", [])
        measures = getattr(self, "measures", None) or [("", None)]

        def describe(prefix: str, m: "_Measure | None", estimator: str, zscore: bool) -> dict[str, Any]:
            label_pairs = m.label_pairs if m is not None else []
            return {"name": estimator_label(estimator, zscore), "estimator": estimator, "zscore": zscore,
                    "description": estimator_description(estimator, zscore, self.k), "column_prefix": prefix,
                    "label_estimator": self._label_estimator(m) if m is not None else "",
                    "pairs": [{"a": a, "b": b, "column": f"{prefix}mi_{pair_key(a, b)}",
                               "estimator": ("mixed (Ross)" if (a, b) in label_pairs else
                                             ("binning" if estimator == "binning" else "ksg"))} for a, b in pairs]}

        settings = [(self.estimator, self.zscore)] + list(self.compare)
        described = [describe(prefix, m, e, z) for (prefix, m), (e, z) in zip(measures, settings)]
        primary = described[0]
        return {
            "pairs": primary["pairs"],
            "estimator": self.estimator, "estimator_name": primary["name"], "estimator_description": primary["description"],
            "label_estimator": getattr(self, "label_estimator", ""),
            "compare": described[1:],
            "k": self.k, "zscore": self.zscore, "noise": self.noise, "base": 2, "units": "bits",
            "null_permutations": self.null,
            "null_quantiles": [0.05, 0.95], "saturation_fraction": SATURATION_FRACTION,
            "reference": self.reference_name, "env_id": self.env_id,
            "probe_N": int(self.probe.shape[0]) if self.probe is not None else 0,
            "probe_every_epochs": self.probe_every, "layers": [n for n, _ in getattr(self, "layers", [])],
            "recorder_seconds": self.seconds, "probe_seconds": self.probe_seconds,
            "optimizer_steps_measured": self.steps_measured,
            "ms_per_step": 1e3 * (self.seconds - self.probe_seconds) / max(1, self.steps_measured),
        }

    def write_meta(self, path: str | Path | None = None) -> Path | None:
        if path is None:
            if self.path is None:
                return None
            path = self.path.with_suffix(".json")
        path = Path(path)
        write_atomic(path, json.dumps(self.meta(), indent=2).encode(), what="recorder metadata")
        return path


def _resume_csv(path: Path, columns: list[str], n: int) -> list[dict[str, Any]]:
    """The first ``n`` rows of a recorder CSV (numbers as floats, empty cells as NaN), the file cut back to them."""
    try:
        with open(path, newline="") as f:
            lines = list(csv.reader(f))
    except OSError as e:
        raise ValueError(f"{path} cannot be read ({e}); the checkpoint counts {n} Information Plane rows in it") from None
    if not lines or lines[0] != columns or len(lines) - 1 < n:
        raise ValueError(f"{path} holds {max(0, len(lines) - 1)} rows of other columns or fewer than the {n} the checkpoint "
                         "counts; it was changed by hand (restore it, or start the run again)")
    if len(lines) - 1 > n:  # rows an interrupted run wrote after its last checkpoint: they are recorded again
        import io

        buf = io.StringIO(newline="")
        csv.writer(buf).writerows(lines[: n + 1])
        write_atomic(path, buf.getvalue().encode(), what="Information Plane table")

    def value(x: str) -> Any:
        if x == "":
            return math.nan
        try:
            return float(x)
        except ValueError:
            return x

    return [{c: value(x) for c, x in zip(columns, line)} for line in lines[1: n + 1]]


def _fmt(x: Any) -> Any:
    if isinstance(x, float):
        return "" if math.isnan(x) else f"{x:.6g}"
    return x


__all__ = ["ESTIMATORS", "ESTIMATOR_SPECS", "InformationPlaneRecorder", "estimator_description", "estimator_label",
           "information_pairs", "ksg_ceiling_bits", "pair_key", "parse_estimator"]
