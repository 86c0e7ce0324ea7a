"""Shared hand-made rollouts for the tests (importable: pyproject puts tests/ on pythonpath)."""

import gymnasium as gym
import numpy as np
import torch

F64 = torch.float64


class NaNAfter(gym.Wrapper):
    """A Gymnasium env whose observations turn NaN from its ``k``-th step on (a diverging simulator)."""

    def __init__(self, env: gym.Env, k: int) -> None:
        super().__init__(env)
        self.k, self.n = k, 0

    def step(self, a):  # noqa: ANN001, ANN201
        o, r, te, tr, i = self.env.step(a)
        self.n += 1
        if self.n >= self.k:
            o = np.full_like(o, np.nan)
        return o, r, te, tr, i


class CoinEnv(gym.Env):
    """One-step episodes: action 1 succeeds (``info["is_success"]``, SB3's Monitor convention), action 0 fails;
    ``report_every`` > 1 leaves the key out of all but every that-many episodes' infos."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, report_every: int = 1) -> None:
        self.report_every, self.n = report_every, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.n += 1
        info = {"is_success": bool(action == 1)} if self.n % self.report_every == 0 else {}
        return np.zeros(1, np.float32), float(action), True, False, info


class TargetEnv(gym.Env):
    """Match a target shown in the observation, component by component: 1 reward per matching component.

    ``kind="multi_discrete"``: actions MultiDiscrete(nvec), the observation one-hot codes each component's
    target; ``kind="multi_binary"``: actions MultiBinary(len(nvec)), the observation is the 0 / 1 target.
    Episodes last ``horizon`` steps (truncated), each step with a fresh target, so a policy that matches
    every component earns ``horizon * k``; a uniformly random one ``horizon * sum(1 / n_i)``.
    """

    def __init__(self, kind: str = "multi_discrete", nvec: tuple = (3, 3), horizon: int = 10) -> None:
        self.kind, self.horizon = kind, horizon
        self.nvec = np.asarray(nvec if kind == "multi_discrete" else (2,) * len(nvec), np.int64)
        if kind == "multi_discrete":
            self.action_space = gym.spaces.MultiDiscrete(self.nvec)
            self.observation_space = gym.spaces.Box(0.0, 1.0, (int(self.nvec.sum()),), np.float32)
        else:
            self.action_space = gym.spaces.MultiBinary(len(self.nvec))
            self.observation_space = gym.spaces.Box(0.0, 1.0, (len(self.nvec),), np.float32)
        self.offsets = np.cumsum(np.r_[0, self.nvec[:-1]])

    def _obs(self) -> np.ndarray:
        if self.kind == "multi_binary":
            return self.target.astype(np.float32)
        o = np.zeros(int(self.nvec.sum()), np.float32)
        o[self.offsets + self.target] = 1.0
        return o

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.target = self.np_random.integers(0, self.nvec)
        return self._obs(), {}

    def step(self, action):
        a = np.asarray(action)
        assert self.action_space.contains(a), f"{a!r} is not in {self.action_space}"
        r = float((a == self.target).sum())
        self.t += 1
        self.target = self.np_random.integers(0, self.nvec)
        return self._obs(), r, False, self.t >= self.horizon, {}


class BrightSideEnv(gym.Env):
    """An image task: which half of a uint8 image holds the bright column? Discrete(2) actions (0 = left,
    1 = right), 1 reward for the right answer, 10 steps per episode (truncated), a fresh image each step.

    ``layout="hwc"`` gives (8, 8, 1) images (channel-last), ``"chw"`` (3, 8, 8) (channel-first, the column
    bright in every channel), ``"hw"`` (8, 8). A random policy earns 5 per episode, a perfect one 10.
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, layout: str = "hwc", horizon: int = 10, render_mode: str | None = None) -> None:
        self.layout, self.horizon, self.render_mode = layout, horizon, render_mode
        shape = {"hwc": (8, 8, 1), "chw": (3, 8, 8), "hw": (8, 8)}[layout]
        self.observation_space = gym.spaces.Box(0, 255, shape, np.uint8)
        self.action_space = gym.spaces.Discrete(2)

    def _obs(self) -> np.ndarray:
        img = np.full((8, 8), 20, np.uint8)
        img[:, self.column] = 255
        if self.layout == "hwc":
            return img[:, :, None]
        return np.repeat(img[None], 3, 0) if self.layout == "chw" else img

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.column = 0, int(self.np_random.integers(0, 8))
        return self._obs(), {}

    def render(self):
        img = np.full((8, 8), 20, np.uint8)
        img[:, self.column] = 255
        return np.repeat(np.repeat(img, 8, 0), 8, 1)[:, :, None].repeat(3, 2)  # 64 x 64 RGB

    def step(self, action):
        r = float(int(action) == int(self.column >= 4))
        self.t += 1
        self.column = int(self.np_random.integers(0, 8))
        return self._obs(), r, False, self.t >= self.horizon, {}


class DictActionEnv(gym.Env):
    """An env whose actions are a Dict space (which no action distribution is written for)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Dict({"move": gym.spaces.Discrete(3), "fire": gym.spaces.MultiBinary(1)})

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), 0.0, True, False, {}


def estimator_trajectory() -> dict[str, torch.Tensor]:
    """T=5, N=2 with a termination, two truncations, a terminal on the last row and a rollout cut.

    env 0: t=1 terminated, t=3 truncated (V(final obs)=10 differs from V(reset obs)=v[4]=4), t=4 cut
           (next_values[4] = V(obs_T) = 2).
    env 1: t=2 truncated (V(final obs)=6), t=4 terminated (next_values[4]=100 must be ignored).
    Inside episodes next_values[t] == values[t+1], as the runner guarantees.
    """
    # columns: env 0, env 1
    rewards = torch.tensor([[1., 0.], [2., 1.], [3., -1.], [4., 2.], [5., 3.]], dtype=F64)
    values = torch.tensor([[2., 2.], [4., 2.], [2., 4.], [6., 2.], [4., 2.]], dtype=F64)
    next_values = torch.tensor([[4., 2.], [8., 4.], [6., 6.], [10., 2.], [2., 100.]], dtype=F64)
    terminated = torch.tensor([[0, 0], [1, 0], [0, 0], [0, 0], [0, 1]], dtype=torch.bool)
    truncated = torch.tensor([[0, 0], [0, 0], [0, 1], [1, 0], [0, 0]], dtype=torch.bool)
    return dict(rewards=rewards, values=values, next_values=next_values, terminated=terminated,
                dones=terminated | truncated)


def random_policy_return(env, seed: int = 123) -> float:
    """Mean return of one whole episode per copy of a batched drone env under uniform random actions in [−1, 1]."""
    n = env.num_envs
    env.reset(seed=seed)
    g = torch.Generator().manual_seed(0)
    rets, done = torch.zeros(n), torch.zeros(n, dtype=torch.bool)
    while not done.all():
        _, r, te, tr, _ = env.step(torch.rand(n, 4, generator=g) * 2 - 1)
        rets += torch.where(done, 0.0, r)
        done |= te | tr
    return float(rets.mean())


def combat_policy_state(seed: int, obs_dim: int = 35, env_id: str = "reciperl/Combat-v0", side: str | None = None) -> dict:
    """A small random combat policy as a checkpoint state (8-unit ELU actor, head weights ~ N(0, 0.3))."""
    from reciperl.learn.learner import build_model
    from reciperl.policies import policy_spec
    from reciperl.recipe.overrides import to_dict
    from reciperl.recipe.registry import load_recipe

    recipe = load_recipe("ppo", {"network.hidden": (8,), "network.activation": "elu"})
    obs = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    act = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    torch.manual_seed(seed)
    model = build_model(recipe, obs, act)
    with torch.no_grad():
        model.actor_head.weight.normal_(0, 0.3)
    sd = {"recipe": to_dict(recipe), "env_id": env_id, "seed": seed, "policy": policy_spec(obs, act, None),
          "learner": {"model": model.state_dict()}}
    if side is not None:
        sd["side"] = side
    return sd


# ---------------------------------------------------------------------- real processes and signals
def child_env() -> dict:
    """A child process's environment: this checkout's reciperl (not an installed one), one torch thread,
    faulthandler on (a stuck child dumps every thread's stack on SIGABRT)."""
    import os
    from pathlib import Path

    import reciperl

    repo = str(Path(reciperl.__file__).resolve().parents[1])
    path = os.pathsep.join(p for p in (repo, os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1", "PYTHONFAULTHANDLER": "1"}


def csv_rows(path) -> list:
    """The rows of a CSV file as dicts ([] while it does not exist yet)."""
    import csv

    try:
        with open(path) as f:
            return list(csv.DictReader(f))
    except OSError:
        return []


def interrupt_cli(argv: list, cwd, ready, sig: int, timeout: float = 60.0) -> tuple:
    """Start ``python -m reciperl ARGV`` in ``cwd``, send ``sig`` once ``ready()``; its exit status and output.

    The status is None when the child was still running ``timeout`` seconds after the signal; it is
    then aborted, and its output ends with faulthandler's dump of every thread's stack. The child
    writes to files, not pipes: a pipe nobody reads while polling could fill and stall it.
    """
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    import pytest

    out, err = Path(cwd) / "child.out", Path(cwd) / "child.err"
    with out.open("w") as fo, err.open("w") as fe:
        proc = subprocess.Popen([sys.executable, "-m", "reciperl", *argv], cwd=cwd, env=child_env(), stdout=fo, stderr=fe,
                                start_new_session=True)  # a Ctrl-C on pytest is not also the child's
        status = None
        try:
            deadline = time.monotonic() + timeout
            while not ready():
                if proc.poll() is not None:
                    pytest.fail(f"the run ended (status {proc.returncode}) before it could be interrupted:\n"
                                f"{out.read_text()}\n{err.read_text()}")
                if time.monotonic() > deadline:
                    pytest.fail("the run wrote no metrics in time")
                time.sleep(0.005)
            proc.send_signal(sig)
            try:
                status = proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGABRT)  # faulthandler: where every thread is stuck
                proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return status, out.read_text() + err.read_text()


def nested_tensors(obj, prefix: str = "") -> dict:
    """Every tensor of a nested checkpoint structure, keyed by its path."""
    out = {}
    if isinstance(obj, torch.Tensor):
        out[prefix] = obj
    elif isinstance(obj, dict):
        for k, v in obj.items():
            out.update(nested_tensors(v, f"{prefix}.{k}"))
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            out.update(nested_tensors(v, f"{prefix}.{i}"))
    return out


def assert_equal_tensors(a: dict, b: dict, what: str) -> None:
    """Tensor for tensor equality of two :func:`nested_tensors` maps, naming what differs."""
    assert a.keys() == b.keys(), f"{what}: different entries"
    differ = [k for k in a if not torch.equal(a[k], b[k])]
    assert not differ, f"{what}: {len(differ)} tensors differ, e.g. {differ[:3]}"
