"""Task 0: hover to a goal — IsaacLab's ``Isaac-Quadcopter-Direct-v0``, batched on torch.

Reproduced from IsaacLab's ``quadcopter_env.py``:

- observation (12): body linear velocity, body angular velocity, projected gravity ``R(q)ᵀ(0,0,−1)``,
  goal position in the body frame ``R(q)ᵀ(goal − p)``;
- reward per policy step: ``[15 (1 − tanh(d / 0.8)) − 0.05 ‖v_b‖² − 0.01 ‖ω_b‖²] · 0.02`` with
  ``d = ‖goal − p‖``; each term's episode sum is reported (``reward_terms/*``) as IsaacLab logs
  ``Episode_Reward/*``, and the distance at the episode's end as ``final_distance_to_goal``;
- terminated when z < 0.1 or z > 2.0; truncated when the step counter reaches
  ``max_episode_length − 1`` (IsaacLab's ``time_out = episode_length_buf >= max_episode_length − 1``,
  so an episode lasts at most 499 policy steps of the 500 in 10 s);
- reset: level, at rest, at (0, 0, 0.5); goal xy ~ U(−2, 2), z ~ U(0.5, 1.5); on the first reset
  each env's step counter is randomised in [0, 500) so time-outs do not arrive in lockstep.

The env auto-resets in the same step and returns ``info["final_obs"]`` (IsaacLab does not; rsl_rl
then bootstraps time-outs from V(s_t), our ``current_value`` truncation variant).

Speed: the pure per-step computation (dynamics, observation, rewards, terminations) is one function of
tensors, ``BatchedHover._step_core``; ``HoverConfig(compile=True)`` runs it through ``torch.compile``
(``dynamic=False``, one compiled callable per env instance; the first step compiles), the
data-dependent auto-reset stays eager. Eager and compiled run the same code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from reciperl.envs.drones.dynamics import QuadrotorDynamics, QuadrotorParams, QuadrotorState, body_observation


@dataclass(frozen=True)
class HoverConfig:
    """IsaacLab quadcopter task settings."""

    episode_length_s: float = 10.0  # seconds per episode
    lin_vel_reward_scale: float = -0.05  # per (m/s)² of body linear velocity
    ang_vel_reward_scale: float = -0.01  # per (rad/s)² of body angular velocity
    distance_to_goal_reward_scale: float = 15.0  # times 1 − tanh(d / distance_scale)
    distance_scale: float = 0.8  # m, the tanh mapping's length scale
    z_min: float = 0.1  # m, terminate below
    z_max: float = 2.0  # m, terminate above
    start: tuple[float, float, float] = (0.0, 0.0, 0.5)  # m, reset position
    goal_xy: float = 2.0  # goal x, y ~ U(−goal_xy, goal_xy)
    goal_z: tuple[float, float] = (0.5, 1.5)  # goal z ~ U(lo, hi)
    randomize_episode_start: bool = True  # first reset: random step counters in [0, max length)
    compile: bool = False  # torch.compile the per-step computation (first step compiles, ~30-60 s)

    def __post_init__(self) -> None:
        from reciperl.envs.options import check_ranges

        check_ranges(self, {"episode_length_s": "> 0", "distance_scale": "> 0", "goal_xy": ">= 0"}, intervals=("goal_z",))
        if not self.z_min < self.z_max:
            raise ValueError(f"HoverConfig.z_min ({self.z_min}) must be below z_max ({self.z_max}): set env.z_min / env.z_max accordingly")


TERMS = ("lin_vel", "ang_vel", "distance_to_goal")


def goal_reward_terms(state: QuadrotorState, dist: Tensor, cfg: Any, step_dt: float,
                      lin_vel_b: Tensor | None = None) -> list[Tensor]:
    """IsaacLab's three per-step terms ``[lin_vel, ang_vel, distance_to_goal]`` (each ``[N]``), times dt.

    Shared by every drone task that rewards closing in on a goal (Task 0 and Task A); ``cfg`` holds
    ``lin_vel_reward_scale``, ``ang_vel_reward_scale``, ``distance_to_goal_reward_scale`` and
    ``distance_scale``. ``lin_vel_b``: ``state.lin_vel_body()`` if the caller has it already.
    """
    if lin_vel_b is None:
        lin_vel_b = state.lin_vel_body()
    return [
        lin_vel_b.square().sum(-1) * cfg.lin_vel_reward_scale * step_dt,
        state.ang_vel.square().sum(-1) * cfg.ang_vel_reward_scale * step_dt,
        (1 - torch.tanh(dist / cfg.distance_scale)) * cfg.distance_to_goal_reward_scale * step_dt,
    ]


def hover_controller(obs: Tensor, params: QuadrotorParams = QuadrotorParams(), kp: float = 1.5, kd: float = 1.8,
                     k_att: float = 0.3, k_rate: float = 0.035, max_lateral: float = 4.0) -> Tensor:
    """A scripted cascaded PD position controller on the task's own observation (a sanity baseline).

    It lives with the env, not in :mod:`reciperl.experts`, because the combat env's scripted sides
    (``attacker_controller`` / ``defender_controller``, its default opponents) fly it and an env imports
    nothing above its layer; :func:`reciperl.experts.hover.hover_expert` wraps it as the ``hover-pd`` expert.

    Outer loop: desired acceleration ``kp·e_b − kd·v_b`` (e_b the goal in the body frame), lateral
    part capped at ``max_lateral`` m/s², plus gravity compensation: the desired specific force.
    Thrust is its component along body z. Inner loop: roll/pitch moments that turn body z towards
    that force (PD on the small-angle tilt error and the body rates), yaw rate damped. Gains are
    sized for this airframe: 0.01 N·m on 1.4e-5 kg·m² is 714 rad/s² per unit action, so k_att = 0.3,
    k_rate = 0.035 give ωn ≈ 15 rad/s with ζ ≈ 0.8, comfortably inside the 50 Hz control rate.
    """
    v_b, w_b, g_b, e_b = obs[:, 0:3], obs[:, 3:6], obs[:, 6:9], obs[:, 9:12]
    acc = kp * e_b - kd * v_b
    lat = torch.linalg.vector_norm(acc[:, :2], dim=-1, keepdim=True)
    acc = torch.cat((acc[:, :2] * (max_lateral / lat.clamp(min=max_lateral)), acc[:, 2:]), -1)
    force = acc - params.gravity * g_b  # desired specific force in the body frame
    a0 = 2 * params.mass * force[:, 2].clamp(min=0.0) / params.max_thrust - 1
    f = force / torch.linalg.vector_norm(force, dim=-1, keepdim=True).clamp(min=1e-6)
    # positive roll turns body z towards −y, positive pitch towards +x (dynamics' sign convention)
    roll = -k_att * f[:, 1] - k_rate * w_b[:, 0]
    pitch = k_att * f[:, 0] - k_rate * w_b[:, 1]
    yaw = -k_rate * w_b[:, 2]
    return torch.stack((a0, roll, pitch, yaw), -1).clamp(-1.0, 1.0)


class BatchedHover:
    """N quadrotors flying to their goals, behind the torch VecEnv protocol.

    ``reset_every_step`` (default: on for CUDA, off on the CPU): the auto-reset draws fresh episodes
    for every row at every step and keeps them where an episode ended (``torch.where``), so the step
    never asks the device whether one did (a host sync that would stall a GPU's queue every step);
    ``info`` then holds the episode-end keys at every step (``done`` all false on most). Off, the
    reset runs only on steps where some episode ended, which is cheaper on a CPU. The two modes play
    the same episodes until the first reset and then different random ones (the fresh-state draws
    advance the generator at every step in the first).
    """

    def __init__(
        self,
        num_envs: int,
        device: str | torch.device = "cpu",
        params: QuadrotorParams = QuadrotorParams(),
        config: HoverConfig = HoverConfig(),
        dtype: torch.dtype = torch.float32,
    ) -> None:
        self.num_envs = num_envs
        self.device = torch.device(device)
        self.params, self.cfg, self.dtype = params, config, dtype
        self.dyn = QuadrotorDynamics(params, self.device, dtype)
        self.step_dt = params.policy_dt
        self.max_episode_length = int(np.ceil(config.episode_length_s / self.step_dt))
        self.env_id = "reciperl/QuadcopterHover-v0"
        self.evaluation = False  # VecEnv protocol: evaluation envs skip the random episode start
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (12,), np.float32)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(0)
        self.reset_every_step = self.device.type == "cuda"  # see the class docstring
        self.state = self.dyn.reset_state(num_envs)
        self.goal = torch.zeros(num_envs, 3, device=self.device, dtype=dtype)
        self.steps = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self.ep_len = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self.ep_ret = torch.zeros(num_envs, dtype=torch.float64, device=self.device)
        self.term_sums = torch.zeros(num_envs, len(TERMS), dtype=torch.float64, device=self.device)
        # the pure per-step computation, compiled per instance when asked (the eager one otherwise)
        self._core = torch.compile(self._step_core, dynamic=False) if config.compile else self._step_core

    # ------------------------------------------------------------------ resets
    def _fresh(self, n: int) -> tuple[QuadrotorState, Tensor]:
        c = self.cfg
        state = self.dyn.reset_state(n, pos=c.start, device=self.device, dtype=self.dtype)
        u = torch.rand(n, 3, generator=self.generator, device=self.device, dtype=self.dtype)
        goal = torch.empty_like(u)
        goal[:, :2] = (2 * u[:, :2] - 1) * c.goal_xy
        goal[:, 2] = c.goal_z[0] + (c.goal_z[1] - c.goal_z[0]) * u[:, 2]
        return state, goal

    def reset(self, seed: int | None = None) -> Tensor:
        if seed is not None:
            self.generator.manual_seed(seed)
        self.state, self.goal = self._fresh(self.num_envs)
        if self.cfg.randomize_episode_start and not self.evaluation:
            self.steps = torch.randint(0, self.max_episode_length, (self.num_envs,), generator=self.generator, device=self.device)
        else:
            self.steps.zero_()
        self.ep_len.zero_()
        self.ep_ret.zero_()
        self.term_sums.zero_()
        return self._obs()

    def _obs(self) -> Tensor:
        return body_observation(self.state, self.goal)

    # ------------------------------------------------------------------ step
    def _step_core(self, pos: Tensor, lin_vel: Tensor, quat: Tensor, ang_vel: Tensor, wrench: Tensor, goal: Tensor,
                   actions: Tensor) -> tuple[Tensor, ...]:
        """The pure part of ``step`` (tensors in, tensors out; no host sync): the state fields after the
        step, then ``obs``, ``terms [N, 3]``, ``reward``, ``dist`` (to the goal) and ``terminated``."""
        c = self.cfg
        s = self.dyn.step(QuadrotorState(pos, lin_vel, quat, ang_vel, wrench), actions.clamp(-1.0, 1.0))
        obs = body_observation(s, goal)
        dist = torch.linalg.vector_norm(goal - s.pos, dim=-1)
        terms = torch.stack(goal_reward_terms(s, dist, c, self.step_dt, obs[:, 0:3]), -1)
        reward = terms.sum(-1)
        z = s.pos[:, 2]
        terminated = (z < c.z_min) | (z > c.z_max) | ~s.finite()
        return s.pos, s.lin_vel, s.quat, s.ang_vel, s.wrench, obs, terms, reward, dist, terminated

    def step(self, actions: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, dict[str, Any]]:
        s = self.state
        *x, obs, terms, reward, dist, terminated = self._core(s.pos, s.lin_vel, s.quat, s.ang_vel, s.wrench, self.goal,
                                                              actions.to(self.device, self.dtype))
        self.state = QuadrotorState(*x)
        self.steps += 1
        self.ep_len += 1
        truncated = (self.steps >= self.max_episode_length - 1) & ~terminated
        self.ep_ret += reward.to(torch.float64)
        self.term_sums += terms.to(torch.float64)
        info: dict[str, Any] = {}
        done = terminated | truncated
        if self.reset_every_step or bool(done.any()):
            info = {
                "final_obs": obs,
                "done": done,
                "episode_return": self.ep_ret.clone(),
                "episode_length": self.ep_len.clone(),
                "episode_metrics": {
                    **{f"reward_terms/{k}": self.term_sums[:, i].clone() for i, k in enumerate(TERMS)},
                    "episode/final_distance_to_goal": dist.clone(),
                },
            }
            fresh, goal = self._fresh(self.num_envs)
            self.state = self.state.where(done, fresh)
            self.goal = torch.where(done[:, None], goal, self.goal)
            self.steps = torch.where(done, 0, self.steps)
            self.ep_len = torch.where(done, 0, self.ep_len)
            self.ep_ret = torch.where(done, 0.0, self.ep_ret)
            self.term_sums = torch.where(done[:, None], 0.0, self.term_sums)
            obs = self._obs()
        return obs, reward, terminated, truncated, info

    # ------------------------------------------------------------------ protocol rest
    def state_dict(self) -> dict[str, Any]:
        return {"supported": True, "state": self.state.as_tensor().cpu().clone(), "goal": self.goal.cpu().clone(),
                "steps": self.steps.cpu().clone(), "ep_len": self.ep_len.cpu().clone(), "ep_ret": self.ep_ret.cpu().clone(),
                "term_sums": self.term_sums.cpu().clone(), "generator": self.generator.get_state()}

    def load_state_dict(self, sd: dict[str, Any]) -> bool:
        self.state = QuadrotorState.from_tensor(sd["state"].to(self.device))
        self.goal = sd["goal"].to(self.device)
        self.steps, self.ep_len = sd["steps"].to(self.device), sd["ep_len"].to(self.device)
        self.ep_ret, self.term_sums = sd["ep_ret"].to(self.device), sd["term_sums"].to(self.device)
        self.generator.set_state(sd["generator"])
        return True

    def render(self, index: int = 0) -> np.ndarray:
        from reciperl.envs.drones.render import draw_top_side

        return draw_top_side(self.state.pos[index].tolist(), self.goal[index].tolist(), self.state.quat[index].tolist(),
                             z_max=self.cfg.z_max, half_width=self.cfg.goal_xy + 0.5)

    def close(self) -> None:
        pass
