"""The recipe: a frozen, typed dataclass tree with one field per ingredient axis.

Every leaf is addressable by a dotted key (``advantage.lam``), which is the one language spoken by
CLI overrides, YAML files and sweeps. Each field carries a one-line ``doc`` in its metadata; that
text is what ``reciperl recipe show`` prints. Validation of values (choices, ranges and impossible
combinations) lives in :func:`validate` so that every way of building a recipe goes through it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any, Collection

# the choices of every ingredient axis come from that axis's registry: a new ingredient is its
# module, its registry entry and its test, and the recipe accepts it. Where the registry is a dict
# (objectives, estimators, trust regions, value losses, schedules, optimisers) the field's choices
# ARE that dict, read at validation time, so a name registered after import is a valid value.
from reciperl.estimators import ESTIMATORS
from reciperl.estimators.truncation import TRUNCATIONS
from reciperl.nn.encoders import CNN_IMPLS, PERIODIC_PADDINGS
from reciperl.nn.init import INITS
from reciperl.nn.mlp import ACTIVATIONS
from reciperl.objectives.policy import SURROGATES
from reciperl.objectives.value import VALUE_LOSS_FNS
from reciperl.optim.factory import OPTIMIZERS
from reciperl.optim.grad_clip import GRAD_CLIP_SCOPES
from reciperl.optim.schedules import KL_ADAPTIVE_VARIANTS, LR_SCHEDULES
from reciperl.trust_region import KL_ESTIMATORS, TRUST_REGIONS
from reciperl.trust_region.early_stop import EARLY_STOP_SCOPES


def _f(default: Any, doc: str, choices: Collection[str] | None = None, **kw: Any) -> Any:
    """A dataclass field with its one-line doc and, for string enums, its valid choices.

    ``choices`` is kept as given (not copied): a registry dict stays live, so what validation and
    ``reciperl recipe show`` read is the registry's current names.
    """
    meta = {"doc": doc}
    if choices is not None:
        meta["choices"] = choices
    if isinstance(default, (list, tuple)):
        return field(default_factory=lambda d=tuple(default): d, metadata=meta, **kw)
    return field(default=default, metadata=meta, **kw)


@dataclass(frozen=True)
class RolloutConfig:
    """How experience is collected each iteration."""

    num_envs: int = _f(8, "parallel environment copies")
    steps_per_env: int = _f(256, "steps collected per environment per iteration (batch = num_envs x steps_per_env)")
    gamma: float = _f(0.99, "discount factor")


@dataclass(frozen=True)
class ObjectiveConfig:
    """The policy loss."""

    kind: str = _f("clip", "policy objective", choices=SURROGATES)
    clip_eps: float = _f(0.2, "PPO clipping range epsilon (kind=clip)")
    kl_beta: float = _f(1.0, "initial KL penalty coefficient beta (kind=kl_penalty)")
    kl_target: float = _f(0.01, "KL target for the adaptive beta (kind=kl_penalty)")
    kl_beta_factor: float = _f(2.0, "multiplier applied to beta when KL leaves [target/1.5, 1.5 target]")


@dataclass(frozen=True)
class TrustRegionConfig:
    """How the size of a policy step is controlled."""

    kind: str = _f("none", "trust-region mechanism", choices=TRUST_REGIONS)
    target_kl: float = _f(0.01, "KL target for early stopping (kind=early_stop)")
    scope: str = _f("step", "where early stopping checks KL", choices=EARLY_STOP_SCOPES)
    kl_estimator: str = _f("analytic", "KL used by early stopping", choices=KL_ESTIMATORS)
    threshold: float = _f(1.0, "stop when KL > threshold x target_kl (SB3 uses 1.5)")
    delta: float = _f(0.01, "KL radius delta of the natural-gradient / TRPO step")
    cg_iters: int = _f(10, "conjugate-gradient iterations")
    cg_tol: float = _f(1e-10, "conjugate-gradient residual tolerance")
    damping: float = _f(0.1, "Fisher damping added as damping * v")
    fvp_subsample: int = _f(4, "use every k-th observation in the Fisher-vector product (1 = all)")
    max_backtracks: int = _f(15, "TRPO line-search trials")
    backtrack_ratio: float = _f(0.8, "TRPO step fraction per trial")
    accept_kl_ratio: float = _f(1.5, "TRPO accepts a step when mean KL <= ratio x delta")


@dataclass(frozen=True)
class AdvantageConfig:
    """The advantage estimator and its parameters."""

    kind: str = _f("gae", "advantage estimator", choices=ESTIMATORS)
    lam: float = _f(0.95, "GAE lambda (kind=gae)")
    rho_bar: float = _f(1.0, "V-trace importance-weight clip rho-bar")
    c_bar: float = _f(1.0, "V-trace trace-cutting clip c-bar")
    baseline: bool = _f(True, "subtract V(s) from the Monte-Carlo return (kind=mc)")
    truncation: str = _f(
        "final_obs",
        "time-limit handling: bootstrap V(final obs) (correct); 'terminal' and 'current_value' are anchor variants",
        choices=TRUNCATIONS,
    )


@dataclass(frozen=True)
class ValueConfig:
    """The value function's loss and how it is optimised."""

    loss: str = _f("mse", "value loss", choices=VALUE_LOSS_FNS)
    coef: float = _f(0.5, "value-loss coefficient in the joint loss")
    half: bool = _f(False, "multiply the squared error by 1/2 inside the loss (CleanRL)")
    clip_eps: float = _f(0.2, "value clipping range (loss=clipped)")
    huber_delta: float = _f(1.0, "Huber delta (loss=huber)")
    optimizer: str = _f("joint", "joint loss with the policy or a separate optimiser", choices=("joint", "separate"))
    lr: float = _f(1e-3, "learning rate of the separate value optimiser")
    epochs: int = _f(5, "epochs of the separate value optimiser")
    minibatches: int = _f(16, "minibatches per epoch of the separate value optimiser")


@dataclass(frozen=True)
class UpdateConfig:
    """The policy optimisation loop of one iteration."""

    epochs: int = _f(10, "passes over the batch (IWPG's M when minibatches=1)")
    minibatches: int = _f(4, "minibatches per epoch (0 = use minibatch_size)")
    minibatch_size: int = _f(0, "samples per minibatch when minibatches=0")
    shuffle: str = _f("each_epoch", "minibatch permutation", choices=("each_epoch", "once"))


@dataclass(frozen=True)
class CodeLevelConfig:
    """The code-level ingredients (section 3.3 of *The Successful Ingredients of Policy Gradient Algorithms*)."""

    obs_norm: bool = _f(False, "observation standardisation with running moments inside the model")
    obs_norm_clip: float = _f(0.0, "clip standardised observations to +-value (0 = no clip)")
    obs_norm_eps: float = _f(1e-8, "epsilon added to the variance of the observation normaliser")
    obs_norm_std_floor: float = _f(0.0, "lower bound on the observation normaliser's std, in observation units: a feature that barely varies in the data is scaled by at most 1/floor instead of 1/sqrt(eps) (0 = no floor; the imitation presets use 1: never magnify a feature)")
    obs_norm_until: int = _f(0, "stop updating the observation normaliser once its moments hold this many samples (0 = never; rsl_rl's EmpiricalNormalization until); the warm-start presets use 1: the imitated policy keeps the dataset's moments")
    adv_norm: str = _f("none", "advantage standardisation scope", choices=("none", "batch", "minibatch"))
    adv_norm_mean: bool = _f(True, "subtract the mean when standardising advantages (false = divide by std only)")
    value_norm: bool = _f(False, "value-target normalisation: the critic predicts returns standardised by their running mean/std (skrl's value preprocessor)")
    reward_scale: bool = _f(False, "divide rewards by the running std of the discounted return")
    reward_clip: float = _f(10.0, "clip scaled rewards to +-value (0 = no clip)")
    grad_clip: float = _f(0.0, "max gradient norm (0 = off)")
    grad_clip_scope: str = _f("global", "parameters the gradient clip covers", choices=GRAD_CLIP_SCOPES)
    entropy_coef: float = _f(0.0, "entropy bonus coefficient (no effect on a fixed Gaussian std)")
    bounds_loss_coef: float = _f(0.0, "weight of the penalty on a Gaussian mean beyond the Box action bounds (rl_games' bounds loss; 0 = off)")
    bounds_loss_margin: float = _f(0.1, "soft bound of that penalty, in half-ranges beyond each bound (0.1: rl_games' 1.1 on [-1, 1])")


@dataclass(frozen=True)
class NoiseConfig:
    """Exploration noise of Gaussian policies."""

    std_mode: str = _f("learned", "std parameterisation", choices=("fixed", "annealed", "learned"))
    std_init: float = _f(1.0, "initial std (fixed value, or annealing start)")
    std_final: float = _f(0.2, "std at the end of training (std_mode=annealed)")
    log_std_min: float = _f(-20.0, "clamp of learned log std, lower bound")
    log_std_max: float = _f(2.0, "clamp of learned log std, upper bound")


@dataclass(frozen=True)
class LRConfig:
    """Learning rate of the policy (and joint) optimiser."""

    lr: float = _f(3e-4, "initial learning rate")
    schedule: str = _f("constant", "learning-rate schedule", choices=LR_SCHEDULES)
    final: float = _f(0.0, "learning rate at the end of training (schedule=linear)")
    kl_variant: str = _f("rsl_rl", "KL-adaptive parameterisation", choices=KL_ADAPTIVE_VARIANTS)
    kl_target: float = _f(0.01, "KL target of the adaptive schedule")
    anneal_value: bool = _f(False, "also anneal the separate value optimiser's learning rate")


@dataclass(frozen=True)
class OptimizerConfig:
    """The optimiser of the policy (and of the joint loss)."""

    kind: str = _f("adam", "optimiser", choices=OPTIMIZERS)
    eps: float = _f(1e-8, "Adam / RMSprop epsilon")
    momentum: float = _f(0.0, "SGD / RMSprop momentum")
    alpha: float = _f(0.99, "RMSprop smoothing constant")


@dataclass(frozen=True)
class NetworkConfig:
    """Structural ingredients of the actor-critic."""

    hidden: tuple[int, ...] = _f((64, 64), "hidden layer sizes (actor and critic alike)")
    activation: str = _f("tanh", "hidden activation", choices=tuple(ACTIVATIONS))
    backend: str = _f("autograd", "what runs the actor-critic's small MLPs on the CPU, in the rollout's per-step actor forward and the update's minibatch step: autograd (torch), numpy (hand-derived forward and backward, clip and Adam on views of the same buffers, several times faster on classic-control networks; refused where it cannot run), auto (numpy where it can run)", choices=("autograd", "numpy", "auto"))
    init: str = _f("orthogonal", "weight init", choices=INITS)
    hidden_gain: float = _f(1.4142135623730951, "orthogonal / Glorot gain of hidden layers")
    policy_head_gain: float = _f(0.01, "gain of the policy output layer")
    value_head_gain: float = _f(1.0, "gain of the value output layer")
    zero_bias: bool = _f(True, "initialise biases to zero")
    shared: bool = _f(False, "one trunk with two heads instead of separate actor and critic")
    actor_obs: tuple[str, ...] = _f((), "observation groups the actor reads (the env's obs_layout names, or a Dict observation's keys; empty = all)")
    critic_obs: tuple[str, ...] = _f((), "observation groups the critic reads (empty = all); 'state' = the env's global state() (a centralised critic)")
    encoder: str = _f("flat", "observation encoder before the MLP: flat, or a CNN over the env's image block", choices=("flat", "cnn"))
    cnn_block: str = _f("", "image block the CNN reads (env obs_shapes key; empty = the env's only one)")
    cnn_filters: tuple[int, ...] = _f((32, 64, 64), "CNN output channels per layer (thesis LiDAR CNN: 32, 64, 64)")
    cnn_kernels: tuple[int, ...] = _f((4, 3, 3), "CNN square kernel size per layer, zero-padded by kernel // 2 (periodic axes: see cnn_periodic_padding)")
    cnn_strides: tuple[int, ...] = _f((2, 2, 2), "CNN stride per layer")
    cnn_activation: str = _f("relu", "CNN activation", choices=tuple(ACTIVATIONS))
    cnn_periodic_padding: str = _f("circular", "padding of the image block's periodic axes (the LiDAR's azimuths, which wrap around 360 degrees): circular, or zeros as every axis was before (checkpoints saved without this key load as zeros)", choices=PERIODIC_PADDINGS)
    cnn_impl: str = _f("conv2d", "how the CNN's convolutions are computed (same parameters and checkpoints under each): nn.Conv2d, channels-last F.conv2d, or im2col (unfold + one matmul per layer)", choices=CNN_IMPLS)


#: what a run learns from (``train.learner``)
LEARNERS = ("policy_gradient", "imitation", "warm_start")


@dataclass(frozen=True)
class TrainConfig:
    """Budget, evaluation, checkpoints and runtime."""

    learner: str = _f("policy_gradient", "what the run learns from: policy_gradient (rewards: the recipe's ingredients), imitation (an expert's labels: the imitation section's BC / DAgger / distillation), warm_start (imitation rounds, a value pre-fit, then policy gradient from the imitated actor)", choices=LEARNERS)
    total_steps: int = _f(100_000, "environment steps to train for")
    eval_every: int = _f(0, "evaluate every this many iterations (0 = only at the end)")
    eval_episodes: int = _f(10, "episodes per deterministic evaluation")
    checkpoint_every: int = _f(0, "write a checkpoint every this many iterations (0 = only at the end)")
    checkpoint_minutes: float = _f(5.0, "also write a checkpoint when this many minutes of wall time passed since the last one, so a kill -9 or a crash loses at most that much (0 = off; each costs one checkpoint write)")
    torch_threads: int = _f(1, "torch intra-op threads (1 is fastest for small nets on 2 cores)")
    device: str = _f("cpu", "torch device")
    loggers: tuple[str, ...] = _f(("tensorboard",), "where metrics go besides metrics.csv (always written): tensorboard, wandb (pip install 'reciperl[wandb]'; WANDB_MODE=offline works without network); empty = the CSV only")


#: DAgger's beta schedules for the rounds i >= 1 (round 0 is the expert's alone)
BETA_SCHEDULES = ("first", "linear", "exponential", "constant")


@dataclass(frozen=True)
class ImitationConfig:
    """Imitation learning (``reciperl imitate``): behaviour cloning, DAgger, teacher-student distillation."""

    algorithm: str = _f("dagger", "bc: fit expert episodes once; dagger: rounds of the beta mixture, every visited state labelled by the expert", choices=("bc", "dagger"))
    loss: str = _f("nll", "negative log-likelihood of the expert's action (discrete or Gaussian), or mse / huber on the Gaussian mean", choices=("nll", "mse", "huber"))
    entropy_coef: float = _f(0.0, "entropy bonus subtracted from the imitation loss")
    l2: float = _f(0.0, "L2 penalty on the policy weights (sum of squares times l2)")
    lr: float = _f(0.0, "learning rate of the supervised fit (0 = lr.lr); a warm start can imitate fast and fine-tune slowly")
    epochs: int = _f(50, "most passes over the dataset per fit (early stopping may end it sooner)")
    batch_size: int = _f(256, "minibatch size of the fit")
    val_fraction: float = _f(0.1, "fraction of the episodes held out for the validation loss (early stopping)")
    patience: int = _f(5, "stop a fit after this many epochs without a lower validation loss (0 = run all epochs)")
    rounds: int = _f(10, "DAgger rounds after round 0 (bc: ignored)")
    episodes_per_round: int = _f(1, "whole episodes every env completes in each round (bc: expert episodes per env)")
    expert_round: bool = _f(True, "round 0 collects with the expert alone (false: the learner acts from round 0, as distillation does)")
    beta: str = _f("first", "beta_i of rounds i >= 1: first = 0 (Ross et al.'s beta_1 = 1 then 0), linear = 1 - i/beta_rounds, exponential = beta_p^i, constant = beta_value", choices=BETA_SCHEDULES)
    beta_p: float = _f(0.5, "base p of the exponential schedule beta_i = p^i")
    beta_rounds: int = _f(5, "rounds over which the linear schedule ramps beta down to 0")
    beta_value: float = _f(0.5, "beta of the constant schedule (0 = the learner always acts: distillation)")
    learner_actions: str = _f("sample", "the learner's action when the mixture picks it: sampled from its distribution, or its mode", choices=("sample", "deterministic"))
    warm_start: bool = _f(True, "retrain from the previous round's weights (false: from a fresh initialisation every round)")
    label_budget: int = _f(0, "total expert labels (queries) the run may use; the last round is cut there (0 = unbounded)")
    expert_obs: str = _f("", "observation group the expert reads (an obs_layout name of the env, e.g. privileged; empty = the whole observation)")
    eval_episodes: int = _f(10, "deterministic validation episodes after each round; the best round is the run's policy")
    value_prefit: int = _f(0, "warm start (train.learner=warm_start): rollouts of the imitated policy whose returns pre-fit the critic before policy-gradient training (they count in the step budget)")


#: which sides train against frozen pools of their opponent's checkpoints
POOL_SIDES = ("defender", "attacker", "both")
POOL_WEIGHTINGS = ("uniform", "pfsp")
FUSE_MODES = ("auto", "always", "never")


@dataclass(frozen=True)
class MultiAgentConfig:
    """Self-play (``reciperl selfplay``): one learner per side, training in chunks, frozen-opponent pools."""

    chunk_steps: int = _f(10_000_000, "env steps per chunk (the thesis: 1e7), rounded up to whole iterations of num_envs x steps_per_env; every side's policy joins its population at each chunk end")
    pool_prob: float = _f(0.0, "S-IPPO: at each chunk end, with this probability a pooled side plays the next chunk against an opponent drawn uniformly from the frozen population (the thesis: 0.2); 0 = IPPO")
    pool_sides: str = _f("defender", "sides that train against frozen pools: defender (the thesis), attacker, or both (symmetric; one side per pooled chunk)", choices=POOL_SIDES)
    pool_envs_fraction: float = _f(0.0, "per-env opponent mixing (beyond the thesis): this fraction of the envs plays frozen opponents, a member drawn per env at each episode start, one batched forward; 0 = off")
    pool_size: int = _f(0, "frozen pool (S-IPPO draws and per-env mixing, beyond the thesis): only the M newest members of the opponent's population (oldest out); 0 = every member so far (the thesis)")
    pool_exclude_latest: bool = _f(False, "frozen pool (beyond the thesis): leave out the opponent's member added at this chunk end (the live opponent's own copy); false = it can be drawn (the thesis)")
    pool_weighting: str = _f("uniform", "per-env mixing's draw of a frozen member at each episode start (beyond the thesis): uniform over the pool, or pfsp (prioritised fictitious self-play: member i with weight (1 - p_i)^pool_pfsp_power, p_i the learner's score against it so far)", choices=POOL_WEIGHTINGS)
    pool_pfsp_power: float = _f(2.0, "pool_weighting=pfsp: the exponent p of the weight (1 - p_i)^p (AlphaStar's f_hard); larger concentrates the draws on the members the learner loses to")
    pool_anchors: tuple[str, ...] = _f((), "per-env mixing (beyond the thesis): permanent scripted members of a side's frozen pool, side=builtin:NAME items, e.g. attacker=builtin:combat-attacker keeps the straight-line script among the attackers the defender mixes against (so it is not forgotten)")
    pool_anchor_prob: float = _f(0.0, "pool_anchors: the probability that a mixing env's new episode is played against an anchor (uniform among them) rather than a frozen member; 0 = the anchors are drawn as pool members like the others (uniform or pfsp)")
    fuse_learners: str = _f("auto", "the sides' rollout forwards and minibatch updates as one batched computation (stacked weights, one batched matmul per layer for both learners; each keeps its own optimiser, clip, KL hooks and callbacks): always, never, or auto (fused where the learners run on CUDA and can fuse; separate on the CPU, where the update's matmuls are arithmetic-bound)", choices=FUSE_MODES)
    eval_episodes: int = _f(32, "deterministic episodes of each side against the scripted opponent at every chunk end (an absolute yardstick; 0 = none)")
    side_overrides: tuple[str, ...] = _f((), "one side's learner settings (beyond the thesis): side:key=value items of the learner sections (objective, trust_region, advantage, value, update, code_level, noise, lr, optimizer), e.g. attacker:noise.std_init=0.05; the other keys stay shared")
    experts: tuple[str, ...] = _f((), "warm start of a self-play run (train.learner=warm_start): one side=expert pair per side, e.g. attacker=builtin:combat-attacker,defender=builtin:combat-defender-balanced; each side imitates its expert against the other side's")


@dataclass(frozen=True)
class Recipe:
    """An algorithm as a composition of ingredients."""

    name: str = _f("custom", "preset name this recipe came from")
    description: str = _f("", "one-line description")
    rollout: RolloutConfig = _f(RolloutConfig(), "experience collection")
    objective: ObjectiveConfig = _f(ObjectiveConfig(), "policy objective")
    trust_region: TrustRegionConfig = _f(TrustRegionConfig(), "trust region")
    advantage: AdvantageConfig = _f(AdvantageConfig(), "advantage estimator")
    value: ValueConfig = _f(ValueConfig(), "value function")
    update: UpdateConfig = _f(UpdateConfig(), "policy update loop")
    code_level: CodeLevelConfig = _f(CodeLevelConfig(), "code-level ingredients")
    noise: NoiseConfig = _f(NoiseConfig(), "exploration noise")
    lr: LRConfig = _f(LRConfig(), "learning rate")
    optimizer: OptimizerConfig = _f(OptimizerConfig(), "optimiser")
    network: NetworkConfig = _f(NetworkConfig(), "network")
    train: TrainConfig = _f(TrainConfig(), "training budget and runtime")
    imitation: ImitationConfig = _f(ImitationConfig(), "imitation learning (reciperl imitate): BC, DAgger, distillation")
    multiagent: MultiAgentConfig = _f(MultiAgentConfig(), "self-play (reciperl selfplay): chunks, populations, frozen-opponent pools")
    env: tuple[tuple[str, Any], ...] = _f(
        (), "env constructor options as env.<name>=value (observation mode, config fields, ...), checked against the env when it is built")


def env_options(recipe: "Recipe") -> dict[str, Any]:
    """The recipe's ``env:`` section as a dict (sorted by name)."""
    return dict(recipe.env)


def leaves(obj: Any, prefix: str = "") -> dict[str, tuple[Any, Any]]:
    """All dotted leaf keys of a recipe as ``{key: (value, dataclass Field)}``."""
    out: dict[str, tuple[Any, Any]] = {}
    for f in fields(obj):
        v = getattr(obj, f.name)
        key = f"{prefix}{f.name}"
        if is_dataclass(v):
            out.update(leaves(v, key + "."))
        elif key == ENV_SECTION:  # free-form: one leaf per option the recipe sets
            out.update({f"{ENV_SECTION}.{k}": (x, f) for k, x in v})
        else:
            out[key] = (v, f)
    return out


#: the recipe section whose keys are the env's own constructor options (validated when the env is built)
ENV_SECTION = "env"
