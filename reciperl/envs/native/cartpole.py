"""Batched CartPole on torch tensors: Gymnasium's CartPole-v1, step for step, for N envs at once.

Dynamics, termination, reward and truncation are Gymnasium's (``classic_control/cartpole.py``,
Barto, Sutton & Anderson 1983 with Florian's 2007 corrected equations, explicit Euler):

    temp   = (F + m_p l θ̇² sin θ) / m_t
    θ̈      = (g sin θ − cos θ · temp) / (l (4/3 − m_p cos² θ / m_t))
    ẍ      = temp − m_p l θ̈ cos θ / m_t
    x += τ ẋ;  ẋ += τ ẍ;  θ += τ θ̇;  θ̇ += τ θ̈

terminated when |x| > 2.4 or |θ| > 12° (strict inequalities, as Gymnasium), reward 1 on every step
including the terminal one, truncated once 500 steps have elapsed (Gymnasium's TimeLimit: both
flags can be set on the same step), reset state U(−0.05, 0.05)⁴. The physics runs in float64 like
Gymnasium's numpy state (``physics_dtype``) and observations are float32. The reset draws of
``reset(seed=int)`` and of the auto-resets come from this env's own ``torch.Generator``, so those
trajectories match Gymnasium's given the same start state and actions, not the same seed.

``reset(seed=[s_0, ..., s_{N-1}])`` instead draws env i's reset exactly as Gymnasium's CartPole-v1
draws it for ``env.reset(seed=s_i)`` (``gymnasium.utils.seeding.np_random(s_i)``: a PCG64 generator
from ``numpy.random.SeedSequence(s_i)``, which takes integers of any size, then
``uniform(-0.05, 0.05, size=4)``), and env i's later auto-resets continue that generator, as in a
Gymnasium vector env seeded with the same list. The test stage of "Analysis of the Information Plane
for Deep Reinforcement Learning Using Proximal Policy Optimization" (seeds 1, 2, 3, 5, 8, ...; the
100th exceeds 2^64) uses it. :meth:`BatchedCartPole.reset_to` starts every env in a given state.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from reciperl.envs.native.vector_view import BatchedVectorEnv


@dataclass(frozen=True)
class CartPoleParams:
    """Gymnasium CartPole-v1's constants."""

    gravity: float = 9.8
    masscart: float = 1.0
    masspole: float = 0.1
    length: float = 0.5  # half the pole's length
    force_mag: float = 10.0
    tau: float = 0.02
    theta_threshold: float = 12 * 2 * math.pi / 360
    x_threshold: float = 2.4
    max_episode_steps: int | None = 500
    reset_low: float = -0.05
    reset_high: float = 0.05

    def __post_init__(self) -> None:
        from reciperl.envs.options import check_ranges

        check_ranges(self, {"masscart": "> 0", "masspole": "> 0", "length": "> 0", "force_mag": ">= 0", "tau": "> 0",
                            "theta_threshold": "> 0", "x_threshold": "> 0", "max_episode_steps": ">= 1"})
        if not self.reset_low <= self.reset_high:
            raise ValueError(f"CartPoleParams.reset_low ({self.reset_low}) must be <= reset_high ({self.reset_high})")

    @property
    def total_mass(self) -> float:
        return self.masspole + self.masscart

    @property
    def polemass_length(self) -> float:
        return self.masspole * self.length


def observation_space(p: CartPoleParams) -> gym.spaces.Box:
    high = np.array([p.x_threshold * 2, np.finfo(np.float32).max, p.theta_threshold * 2, np.finfo(np.float32).max], dtype=np.float32)
    return gym.spaces.Box(-high, high, dtype=np.float32)


def dynamics(state: Tensor, action: Tensor, p: CartPoleParams) -> Tensor:
    """One Euler step of Gymnasium's equations for a batch ``state [N, 4]``, ``action [N]`` in {0, 1}."""
    x, x_dot, theta, theta_dot = state.unbind(-1)
    force = torch.where(action == 1, p.force_mag, -p.force_mag).to(state.dtype)
    costheta, sintheta = torch.cos(theta), torch.sin(theta)
    temp = (force + p.polemass_length * theta_dot.square() * sintheta) / p.total_mass
    thetaacc = (p.gravity * sintheta - costheta * temp) / (p.length * (4.0 / 3.0 - p.masspole * costheta.square() / p.total_mass))
    xacc = temp - p.polemass_length * thetaacc * costheta / p.total_mass
    return torch.stack((x + p.tau * x_dot, x_dot + p.tau * xacc, theta + p.tau * theta_dot, theta_dot + p.tau * thetaacc), -1)


def gymnasium_generators(seeds: Sequence[int]) -> list[np.random.Generator]:
    """One numpy generator per seed, made exactly as Gymnasium's ``Env.reset(seed=s)`` makes it
    (:func:`gymnasium.utils.seeding.np_random`; non-negative Python integers of any size)."""
    from gymnasium.utils import seeding

    out = []
    for s in seeds:
        if isinstance(s, (bool, np.bool_)) or not isinstance(s, (int, np.integer)):
            raise TypeError(f"CartPole seeds must be integers, got {s!r}")
        out.append(seeding.np_random(int(s))[0])
    return out


def gymnasium_reset_states(seeds: Sequence[int], params: CartPoleParams = CartPoleParams()) -> np.ndarray:
    """``[len(seeds), 4]`` float64: the state Gymnasium's CartPole-v1 resets to for each seed
    (``np_random.uniform(low=-0.05, high=0.05, size=(4,))`` right after seeding)."""
    rngs = gymnasium_generators(seeds)
    return np.stack([g.uniform(low=params.reset_low, high=params.reset_high, size=(4,)) for g in rngs]) if rngs else np.zeros((0, 4))


class BatchedCartPole:
    """N CartPoles behind the torch VecEnv protocol, auto-resetting in the same step."""

    def __init__(
        self,
        num_envs: int,
        device: str | torch.device = "cpu",
        params: CartPoleParams = CartPoleParams(),
        physics_dtype: torch.dtype = torch.float64,
        obs_dtype: torch.dtype = torch.float32,
    ) -> None:
        if num_envs < 1:
            raise ValueError("num_envs must be >= 1")
        self.num_envs = num_envs
        self.device = torch.device(device)
        self.params = params
        self.physics_dtype, self.obs_dtype = physics_dtype, obs_dtype
        self.single_observation_space = observation_space(params)
        self.single_action_space = gym.spaces.Discrete(2)
        self.env_id = "reciperl/CartPole-v1"
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(0)
        self.state = torch.zeros(num_envs, 4, dtype=physics_dtype, device=self.device)
        self.steps = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self.ep_ret = torch.zeros(num_envs, dtype=torch.float64, device=self.device)
        self.np_generators: list[np.random.Generator] | None = None  # per-env Gymnasium streams after reset(seed=[...])

    def _draw(self, n: int) -> Tensor:
        p = self.params
        u = torch.rand(n, 4, generator=self.generator, dtype=self.physics_dtype, device=self.device)
        return p.reset_low + (p.reset_high - p.reset_low) * u

    def _draw_gym(self, rows: Sequence[int]) -> Tensor:
        p = self.params
        assert self.np_generators is not None
        u = np.stack([self.np_generators[i].uniform(low=p.reset_low, high=p.reset_high, size=(4,)) for i in rows])
        return torch.as_tensor(u, device=self.device).to(self.physics_dtype)

    def reset(self, seed: int | Sequence[int] | None = None) -> Tensor:
        """Reset every env. ``seed``: an int seeds this env's torch generator (the draws are not
        Gymnasium's); a sequence of ``num_envs`` integers (any size) gives env i Gymnasium's reset for
        seed i, and its later auto-resets continue Gymnasium's stream for that seed."""
        if seed is not None and not isinstance(seed, (int, np.integer)):
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"reset(seed=[...]) needs one seed per env: got {len(seeds)} for {self.num_envs} envs")
            self.np_generators = gymnasium_generators(seeds)
            state = self._draw_gym(range(self.num_envs))
            return self.reset_to(state)
        self.np_generators = None
        if seed is not None:
            self.generator.manual_seed(int(seed))
        self.state = self._draw(self.num_envs)
        self.steps.zero_()
        self.ep_ret.zero_()
        return self.state.to(self.obs_dtype)

    def reset_to(self, states: Tensor | np.ndarray) -> Tensor:
        """Start a new episode in every env from ``states`` ``[num_envs, 4]`` (x, ẋ, θ, θ̇); returns the observations."""
        self.set_state(torch.as_tensor(states))
        self.steps.zero_()
        self.ep_ret.zero_()
        return self.state.to(self.obs_dtype)

    def set_state(self, state: Tensor) -> None:
        """Put every copy in a given physical state (for tests and analyses)."""
        self.state = state.to(device=self.device, dtype=self.physics_dtype).reshape(self.num_envs, 4).clone()

    def step(self, actions: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, dict[str, Any]]:
        p = self.params
        a = actions.reshape(self.num_envs).to(self.device)
        self.state = dynamics(self.state, a, p)
        x, theta = self.state[:, 0], self.state[:, 2]
        terminated = (x < -p.x_threshold) | (x > p.x_threshold) | (theta < -p.theta_threshold) | (theta > p.theta_threshold)
        self.steps += 1
        self.ep_ret += 1.0
        if p.max_episode_steps is not None:
            truncated = self.steps >= p.max_episode_steps
        else:
            truncated = torch.zeros_like(terminated)
        done = terminated | truncated
        reward = torch.ones(self.num_envs, dtype=self.obs_dtype, device=self.device)
        info: dict[str, Any] = {}
        obs = self.state.to(self.obs_dtype)
        if bool(done.any()):
            info = {"final_obs": obs, "done": done, "episode_return": self.ep_ret.clone(), "episode_length": self.steps.clone()}
            if self.np_generators is None:
                fresh = self._draw(self.num_envs)  # one draw for all rows keeps this branch-free per env
                self.state = torch.where(done[:, None], fresh, self.state)
            else:  # per-env Gymnasium streams: only the envs that reset draw, in env order
                rows = done.nonzero().squeeze(-1)
                self.state = self.state.clone()
                self.state[rows] = self._draw_gym(rows.tolist())
            self.steps = torch.where(done, 0, self.steps)
            self.ep_ret = torch.where(done, 0.0, self.ep_ret)
            obs = self.state.to(self.obs_dtype)
        return obs, reward, terminated, truncated, info

    def state_dict(self) -> dict[str, Any]:
        out = {"supported": True, "state": self.state.cpu().clone(), "steps": self.steps.cpu().clone(), "ep_ret": self.ep_ret.cpu().clone(),
               "generator": self.generator.get_state()}
        if self.np_generators is not None:
            out["np_generators"] = [g.bit_generator.state for g in self.np_generators]
        return out

    def load_state_dict(self, state: dict[str, Any]) -> bool:
        self.state = state["state"].to(self.device)
        self.steps = state["steps"].to(self.device)
        self.ep_ret = state["ep_ret"].to(self.device)
        self.generator.set_state(state["generator"])
        self.np_generators = None
        if state.get("np_generators") is not None:
            self.np_generators = []
            for st in state["np_generators"]:
                g = np.random.Generator(np.random.PCG64())
                g.bit_generator.state = st
                self.np_generators.append(g)
        return True

    def render(self, index: int = 0) -> np.ndarray:
        from reciperl.envs.native.render import draw_cartpole

        s = self.state[index].tolist()
        return draw_cartpole(s[0], s[2], self.params)

    def close(self) -> None:
        pass


class CartPoleTwinEnv(gym.Env):
    """Single-env Gymnasium view (``gymnasium.make("reciperl/CartPole-v1")``); TimeLimit comes from make."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, render_mode: str | None = None) -> None:
        self.core = BatchedCartPole(1, params=CartPoleParams(max_episode_steps=None))
        self.observation_space = self.core.single_observation_space
        self.action_space = self.core.single_action_space
        self.render_mode = render_mode
        self._terminated = False

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if seed is None and not hasattr(self, "_seeded"):
            seed = int(self.np_random.integers(2**31))
        self._seeded = True
        obs = self.core.reset(seed)
        self._terminated = False
        return obs[0].numpy(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        p = self.core.params
        self.core.state = dynamics(self.core.state, torch.as_tensor([int(action)]), p)
        x, theta = float(self.core.state[0, 0]), float(self.core.state[0, 2])
        terminated = x < -p.x_threshold or x > p.x_threshold or theta < -p.theta_threshold or theta > p.theta_threshold
        reward = 0.0 if self._terminated else 1.0  # Gymnasium: 0 for steps past a termination
        self._terminated = self._terminated or terminated
        return self.core.state[0].to(torch.float32).numpy(), reward, terminated, False, {}

    def render(self) -> np.ndarray | None:
        return self.core.render(0) if self.render_mode == "rgb_array" else None


class CartPoleTwinVectorEnv(BatchedVectorEnv):
    """numpy VectorEnv view for ``gymnasium.make_vec("reciperl/CartPole-v1", num_envs=N)``.

    Autoreset is SAME_STEP: ``infos["final_obs"]`` / ``infos["_final_obs"]`` carry the last
    observation of episodes that ended in this step (``envs/native/vector_view.BatchedVectorEnv``,
    which also passes ``episode_return`` / ``episode_length`` through). ``core`` is the torch env.
    """

    def __init__(self, num_envs: int = 1, max_episode_steps: int = 500, render_mode: str | None = None) -> None:
        super().__init__(BatchedCartPole(num_envs, params=CartPoleParams(max_episode_steps=max_episode_steps)), render_mode)
        self.core = self.env
