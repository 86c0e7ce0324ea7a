"""The test stage of the Information Plane protocol: 100 episodes from fixed Fibonacci seeds.

"Analysis of the Information Plane for Deep Reinforcement Learning Using Proximal Policy
Optimization" evaluates the policy before every collection on 100 episodes whose seeds are the
Fibonacci numbers 1, 2, 3, 5, 8, ... (the 100th, 573147844013817084101, exceeds 2^64), and records
the states visited, the action distributions and their entropies. Fixed seeds make the stages
comparable: every stage starts from the same 100 initial states.

The episodes are played by the one evaluator,
:func:`~reciperl.evaluate.evaluation.evaluate_policy`, one env copy per seed. On CartPole
(``CartPole-v1`` or its batched twin ``reciperl/CartPole-v1``) the 100 episodes run at once on the
twin (:class:`~reciperl.envs.native.cartpole.BatchedCartPole`), each env reset exactly as
Gymnasium's ``env.reset(seed=s)`` resets it (``reset(seed=[...])``; tests check the states and whole
episodes against Gymnasium). Any other Gymnasium id runs in Gymnasium copies seeded with the same
list (:class:`~reciperl.evaluate.seeded.SeedListGymVecEnv`: slower, but the same draws by
construction). Only each copy's first episode is recorded.

Nothing here touches a random stream of training: actions are the policy's mode or samples from the
stage's own generator, re-seeded at every stage (so successive stages use common random numbers and
differ only by the policy), and the envs are fresh copies with their own generators.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
import torch
from torch import Tensor

from reciperl.learn.callbacks import Callback

if TYPE_CHECKING:  # pragma: no cover
    from reciperl.learn.runner import Runner
    from reciperl.nn.actor_critic import ActorCritic

#: the env ids the batched twin runs (Gymnasium's CartPole-v1 and the twin itself)
CARTPOLE_IDS = ("CartPole-v1", "reciperl/CartPole-v1")


def fibonacci_seeds(n: int = 100) -> list[int]:
    """The first ``n`` distinct Fibonacci numbers from 1: 1, 2, 3, 5, 8, ... (Python ints, any size)."""
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    out: list[int] = []
    a, b = 1, 2
    while len(out) < n:
        out.append(a)
        a, b = b, a + b
    return out


@dataclass
class TestStageResult:
    """One test stage: ``E`` episodes, padded to the longest (``T`` steps).

    ``states[e, t]`` is the observation the action of step t was chosen on (NaN after the episode
    ended); ``probs`` the action probabilities (discrete actions) or the distribution parameters
    (continuous ones) at that state, ``entropies`` the policy's entropy there. Both are None for a
    plain policy (a reference controller) that has no distribution.
    """

    __test__ = False  # not a pytest class

    seeds: list[int]
    returns: np.ndarray  # [E] float64
    lengths: np.ndarray  # [E] int64
    states: np.ndarray  # [E, T, D] float32
    actions: np.ndarray  # [E, T] int64 (-1 after the end) or [E, T, A] float32 (NaN after the end)
    probs: np.ndarray | None = None  # [E, T, A] float32
    entropies: np.ndarray | None = None  # [E, T] float32
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def mean_return(self) -> float:
        return float(self.returns.mean())

    def episode_entropy(self) -> np.ndarray:
        """Mean entropy over each episode's steps ``[E]`` (NaN without a distribution)."""
        if self.entropies is None:
            return np.full(len(self.seeds), np.nan)
        with np.errstate(invalid="ignore"):
            return np.nanmean(self.entropies, axis=1)

    def visited_states(self) -> np.ndarray:
        """Every visited state ``[sum(lengths), D]``, episode by episode."""
        return np.concatenate([self.states[e, : int(n)] for e, n in enumerate(self.lengths)], 0)


class TestStage:
    """Runs the test episodes of a policy (see the module doc).

    Args:
        env: a Gymnasium id; the CartPole ids run batched on the twin.
        episodes: how many episodes (seeds ``fibonacci_seeds(episodes)`` unless ``seeds`` is given).
        seeds: explicit seeds, one per episode (non-negative integers of any size).
        deterministic: act by the distribution's mode instead of sampling.
        seed: the seed of the stage's own action-sampling generator (re-seeded at every run).
        max_steps: the episode cap (default: the env's time limit, 500 on CartPole; 1000 if it has none).
        options: keyword arguments of ``gymnasium.make`` for a non-CartPole id.
    """

    __test__ = False  # not a pytest class

    def __init__(self, env: str = "CartPole-v1", episodes: int = 100, seeds: list[int] | None = None,
                 deterministic: bool = False, seed: int = 0, max_steps: int | None = None,
                 options: dict[str, Any] | None = None) -> None:
        if not isinstance(env, str):
            raise TypeError(f"the test stage needs a Gymnasium id, got {env!r}")
        self.env_id = env
        self.seeds = list(seeds) if seeds is not None else fibonacci_seeds(episodes)
        if not self.seeds:
            raise ValueError("the test stage needs at least one episode")
        self.deterministic, self.seed = deterministic, seed
        self.options = dict(options or {})
        self.twin = env in CARTPOLE_IDS and not self.options
        self.max_steps = max_steps
        self.generator = torch.Generator()

    @property
    def episodes(self) -> int:
        return len(self.seeds)

    # ------------------------------------------------------------------ envs
    def _env(self) -> tuple[Any, int]:
        """The stage's env, one copy per episode, and its episode cap.

        The cap is the env's own truncation (500 steps on CartPole, the time limit of a Gymnasium id,
        1000 without one) or ``max_steps`` where that is shorter: an episode still running at the cap
        is truncated there, so it counts ``cap`` steps, as a test stage that stops at the cap counts it.
        """
        if self.twin:
            from reciperl.envs.native.cartpole import BatchedCartPole, CartPoleParams

            cap = min(self.max_steps or 500, 500)
            return BatchedCartPole(self.episodes, params=CartPoleParams(max_episode_steps=cap)), cap
        import gymnasium as gym

        import reciperl  # noqa: F401  (registers the native ids)
        from reciperl.evaluate.seeded import SeedListGymVecEnv

        spec_cap = self.options.get("max_episode_steps", getattr(gym.spec(self.env_id), "max_episode_steps", None))
        cap = (min(self.max_steps, spec_cap) if spec_cap else self.max_steps) if self.max_steps else (spec_cap or 1000)
        options = {**self.options, "max_episode_steps": cap}
        return SeedListGymVecEnv(lambda: gym.make(self.env_id, **options), self.episodes), cap

    # ------------------------------------------------------------------ one stage
    @torch.no_grad()
    def run(self, model: "ActorCritic | None" = None, policy: Callable[[Tensor], Tensor] | None = None) -> TestStageResult:
        """Run the episodes with ``model`` (an ActorCritic: distribution recorded) or ``policy``
        (observations ``[B, D]`` → actions ``[B]``, e.g. :class:`~reciperl.experts.lqr.CartPoleLQR`).

        The episodes are played by :func:`~reciperl.evaluate.evaluation.evaluate_policy` (one copy per
        seed); the stage's actor only chooses the actions (the mode, or a sample from the stage's
        generator) and records what it saw and did.
        """
        from reciperl.evaluate.evaluation import evaluate_policy

        if (model is None) == (policy is None):
            raise ValueError("give exactly one of model= or policy=")
        self.generator.manual_seed(self.seed)
        env, cap = self._env()
        device = next(model.parameters()).device if model is not None else torch.device("cpu")
        states: list[Tensor] = []
        actions: list[Tensor] = []
        discrete = model.dist.discrete if model is not None else None

        def act(obs: Tensor) -> Tensor:
            nonlocal discrete
            o = obs.to(device=device, dtype=torch.float32)
            if model is not None:
                params = model.dist_params(o)
                a = model.dist.mode(params) if self.deterministic else model.dist.sample(params, self._gen(device))
            else:
                a = policy(o)  # type: ignore[misc]
                discrete = not torch.is_floating_point(a)
            a = a.cpu()
            states.append(o.cpu())
            actions.append(a)
            return a

        try:
            ev = evaluate_policy(act, env, self.episodes, self.seeds, max_steps=cap)
        finally:
            env.close()
        returns = np.asarray(ev["returns"], dtype=np.float64)
        lengths = torch.as_tensor(ev["lengths"], dtype=torch.int64)
        cut = int(lengths.max())  # the last episode ended on the last step played
        valid = torch.arange(cut)[None, :] < lengths[:, None]  # [E, T]
        S = torch.stack(states, 1)[:, :cut]  # [E, T, D]
        A = torch.stack(actions, 1)[:, :cut]
        vmask = valid.reshape(valid.shape + (1,) * (A.dim() - 2))
        A = torch.where(vmask, A.long(), -1) if discrete else torch.where(vmask, A.float(), torch.nan)
        P = H = None
        if model is not None:  # the distribution at every visited state, in one batched forward
            params = model.dist_params(S.reshape(-1, S.shape[-1]).to(device)).reshape(S.shape[0], cut, -1)
            H = torch.where(valid, model.dist.entropy(params).float().cpu(), torch.nan).numpy()
            P = (model.dist.probs(params) if model.dist.discrete else params).float().cpu()
            P = torch.where(valid[..., None], P, torch.nan).numpy()
        S = torch.where(valid[..., None], S.float(), torch.nan)
        return TestStageResult(self.seeds, returns, lengths.numpy(), S.numpy(), A.numpy(), P, H)

    def _gen(self, device: torch.device) -> torch.Generator:
        if device.type == self.generator.device.type:
            return self.generator
        if getattr(self, "_dev_gen", None) is None or self._dev_gen.device.type != device.type:
            self._dev_gen = torch.Generator(device=device)
        self._dev_gen.manual_seed(self.seed)
        return self._dev_gen


def probe_states(stage: TestStage, n: int, model: "ActorCritic | None" = None,
                 reference: Callable[[Tensor], Tensor] | None = None, seed: int = 0) -> Tensor:
    """A fixed probe set of ``n`` test-stage states (float32 ``[n, D]``).

    Half comes from the test episodes of ``model`` (the initial policy: the states an untrained
    policy reaches), half from those of ``reference`` (a controller that balances: the states a
    good policy keeps visiting); all from ``model`` without a reference. Subsampled without
    replacement by a generator seeded ``seed`` (never the global one); fewer than ``n`` states when
    the episodes visit fewer.
    """
    if n <= 0:
        raise ValueError(f"the probe needs n > 0 states, got {n}")
    sources = []
    if model is not None:
        sources.append(stage.run(model=model).visited_states())
    if reference is not None:
        sources.append(stage.run(policy=reference).visited_states())
    if not sources:
        raise ValueError("probe_states needs a model or a reference policy")
    g = torch.Generator()
    g.manual_seed(seed)
    want = [n // len(sources) + (1 if i < n % len(sources) else 0) for i in range(len(sources))]
    take = [min(w, len(s)) for w, s in zip(want, sources)]
    for i, s in enumerate(sources):  # a source with too few states: the others make up the difference
        extra = min(n - sum(take), len(s) - take[i])
        take[i] += max(0, extra)
    picked = [s[torch.randperm(len(s), generator=g)[:t].sort().values.numpy()] for t, s in zip(take, sources)]
    return torch.as_tensor(np.concatenate(picked, 0), dtype=torch.float32)


class TestStageRecorder(Callback):
    """The test stage as a callback: before every collection (and once after training), with the
    current policy; per-episode returns, lengths and mean entropies of every stage, and the full
    trajectories (states, action probabilities, entropies, actions) of ``trajectory_stages`` evenly
    spaced stages (first and last included; all of them when there are no more).

    Args:
        stage: the :class:`TestStage` (default: built from the runner's env id at training start).
        trajectory_stages: how many stages keep their trajectories (0: none; None: all).
        final: also run a stage after the last update.
        every: run the stage before every ``every``-th collection only (iterations 0, every, 2·every, …;
            1: before every collection, the paper's protocol). Over a 1e6-step CartPole run nearly
            every stage plays 100 whole 500-step episodes, so a stage every second collection halves
            the test stage's cost; each recorder row then carries the latest stage's return.
    """

    __test__ = False  # not a pytest class
    state_key = "test_stage"  # its state in checkpoints (see state_dict)

    def __init__(self, stage: TestStage | None = None, trajectory_stages: int | None = 20, final: bool = True,
                 every: int = 1) -> None:
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"TestStageRecorder: every must be an integer >= 1, not {every!r}")
        self.stage = stage
        self.every = every
        self.trajectory_stages = trajectory_stages
        self.final = final
        self.summaries: list[dict[str, Any]] = []
        self.trajectories: list[tuple[int, TestStageResult]] = []
        self._keep: set[int] | None = None
        self.last: TestStageResult | None = None
        self.seconds = 0.0
        self._restored = False  # load_state_dict ran: the stages kept were chosen when the run started

    def on_training_start(self, runner: "Runner") -> None:
        if self.stage is None:
            self.stage = TestStage(runner.env_id)
        if self._restored:
            return
        todo = range(runner.iteration, max(runner.iteration, runner.num_iterations))
        planned = sum(1 for i in todo if i % self.every == 0) + (1 if self.final else 0)
        if self.trajectory_stages is None or planned <= self.trajectory_stages:
            self._keep = None
        else:
            self._keep = {int(i) for i in np.unique(np.linspace(0, planned - 1, max(1, self.trajectory_stages)).round())}

    def on_rollout_start(self, runner: "Runner") -> None:
        if runner.iteration % self.every == 0:
            self._run(runner, after_training=False)

    def on_training_end(self, runner: "Runner") -> None:
        if self.final:
            self._run(runner, after_training=True)

    def _run(self, runner: "Runner", after_training: bool) -> None:
        import time

        if self.stage is None:
            self.stage = TestStage(runner.env_id)
        t0 = time.perf_counter()
        res = self.stage.run(model=runner.model)
        self.seconds += time.perf_counter() - t0
        i = len(self.summaries)
        self.summaries.append({"stage": i, "iteration": runner.iteration, "global_step": runner.global_step,
                               "after_training": after_training, "returns": res.returns, "lengths": res.lengths,
                               "entropy": res.episode_entropy()})
        if self.trajectory_stages != 0 and (self._keep is None or i in self._keep):
            self.trajectories.append((i, res))
        self.last = res

    # ------------------------------------------------------------------ checkpoints (the callback-state protocol)
    def state_dict(self) -> dict[str, Any]:
        """Every stage so far (summaries, kept trajectories as tensors), which stages keep trajectories
        (chosen at the run's start over all its stages), the last stage's returns (what the recorder's
        rows read) and the options (``config``: how ``reciperl resume`` rebuilds the recorder)."""
        t = torch.as_tensor
        st = self.stage
        config = None if st is None else {"env": st.env_id, "seeds": [str(x) for x in st.seeds], "deterministic": st.deterministic,
                                          "seed": st.seed, "max_steps": st.max_steps, "options": dict(st.options)}
        out: dict[str, Any] = {
            "config": {"stage": config, "trajectory_stages": self.trajectory_stages, "final": self.final, "every": self.every},
            "keep": sorted(self._keep) if self._keep is not None else None, "seconds": self.seconds,
            "summaries": [{**s, "returns": t(s["returns"]), "lengths": t(s["lengths"]), "entropy": t(s["entropy"])}
                          for s in self.summaries],
            "trajectories": [{"index": i, "returns": t(r.returns), "lengths": t(r.lengths), "states": t(r.states),
                              "actions": t(r.actions), "probs": None if r.probs is None else t(r.probs),
                              "entropies": None if r.entropies is None else t(r.entropies)} for i, r in self.trajectories],
            "last": None if self.last is None else {"returns": t(self.last.returns), "lengths": t(self.last.lengths)},
        }
        return out

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output (the stage itself is this recorder's own)."""
        def a(x: Any) -> Any:
            return None if x is None else x.numpy()

        seeds = list(self.stage.seeds) if self.stage is not None else []
        self._keep = set(int(i) for i in state["keep"]) if state["keep"] is not None else None
        self.seconds = float(state["seconds"])
        self.summaries = [{**s, "returns": a(s["returns"]), "lengths": a(s["lengths"]), "entropy": a(s["entropy"])}
                          for s in state["summaries"]]
        self.trajectories = [(int(r["index"]), TestStageResult(seeds, a(r["returns"]), a(r["lengths"]), a(r["states"]),
                                                               a(r["actions"]), a(r["probs"]), a(r["entropies"])))
                             for r in state["trajectories"]]
        last = state["last"]
        self.last = None if last is None else TestStageResult(seeds, a(last["returns"]), a(last["lengths"]),
                                                              np.zeros((len(seeds), 0, 0), np.float32),
                                                              np.zeros((len(seeds), 0), np.int64))
        self._restored = True

    def arrays(self) -> dict[str, np.ndarray]:
        """Everything recorded as arrays (what :meth:`save` writes)."""
        if not self.summaries:
            return {}
        stage = self.stage
        out: dict[str, np.ndarray] = {
            "seeds": np.array([str(s) for s in stage.seeds]),  # strings: the largest exceed int64
            "stage_iteration": np.array([s["iteration"] for s in self.summaries], dtype=np.int64),
            "stage_global_step": np.array([s["global_step"] for s in self.summaries], dtype=np.int64),
            "stage_after_training": np.array([s["after_training"] for s in self.summaries]),
            "returns": np.stack([s["returns"] for s in self.summaries]),
            "lengths": np.stack([s["lengths"] for s in self.summaries]),
            "mean_entropy": np.stack([s["entropy"] for s in self.summaries]).astype(np.float32),
        }
        if self.trajectories:
            T = max(r.states.shape[1] for _, r in self.trajectories)

            def pad(a: np.ndarray | None, fill: float) -> np.ndarray:
                assert a is not None
                w = [(0, 0)] * a.ndim
                w[1] = (0, T - a.shape[1])
                return np.pad(a, w, constant_values=fill)

            out["trajectory_stage"] = np.array([i for i, _ in self.trajectories], dtype=np.int64)
            out["states"] = np.stack([pad(r.states, np.nan) for _, r in self.trajectories])
            first = self.trajectories[0][1]
            out["actions"] = np.stack([pad(r.actions, -1 if r.actions.dtype.kind == "i" else np.nan) for _, r in self.trajectories])
            if first.probs is not None:
                out["probs"] = np.stack([pad(r.probs, np.nan) for _, r in self.trajectories])
                out["entropies"] = np.stack([pad(r.entropies, np.nan) for _, r in self.trajectories])
        return out

    def save(self, path: str | Path) -> Path:
        """Write :meth:`arrays` as a compressed ``.npz``."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **self.arrays())
        return path


def load_test_stage(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a saved test stage (seeds back as Python ints)."""
    with np.load(path, allow_pickle=False) as z:
        out = {k: z[k] for k in z.files}
    if "seeds" in out:
        out["seeds"] = [int(s) for s in out["seeds"]]  # type: ignore[assignment]
    return out


__all__ = ["CARTPOLE_IDS", "TestStage", "TestStageRecorder", "TestStageResult", "fibonacci_seeds",
           "load_test_stage", "probe_states"]
