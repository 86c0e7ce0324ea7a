"""Task B: 1-vs-1 drone combat, batched on torch.

The game of chapter 5 of the thesis *Autonomous Drone Control: A Reinforcement Learning Approach*
(Hansen); equation numbers below are that chapter's. Where each constant comes from (the thesis, or
ours where the thesis gives none, with the reason) is recorded in one place: ``CombatConfig``.

``N`` independent combats, agents ``("attacker", "defender")``, both IsaacLab's Crazyflie under the
same action map (``Box(−1, 1, (4,))`` each: thrust, roll, pitch, yaw moments; eq. 6–8). The env
is a dict of agents (the multi-agent protocol ``reciperl.envs.multiagent.MultiAgentVecEnv``): ``reset`` and
``step`` take and return ``{agent: [N, ...]}`` dicts, with **one** episode-level ``terminated`` /
``truncated`` per env shared by both agents (IsaacLab's multi-agent envs reset an env only when all its
agents are done). Both drones are simulated by one ``QuadrotorDynamics.step`` on a stacked ``[2N]``
state: rows ``0 … N−1`` are the attackers, rows ``N … 2N−1`` the defenders.

Arena x, y ∈ [−6, 6], z ∈ [0, 3]. A fixed target ``T`` per env, ``(0, 0, 1)`` by default, its xy
optionally shifted per episode by U(±``target_xy``). Spawns: attacker at a horizontal distance
U(4, 5) m from ``T`` at a uniform bearing, defender U(0.5, 1.5) m from ``T`` at its own uniform bearing;
altitudes U(0.5, 1.5) m, level, at rest, yaw U(−π, π).

Events, once per policy step, with a **swept** check (at a 10 m/s closing speed the drones cover 20 cm
per step, more than the 12 cm interception radius, so checking the sampled instants misses passes):
each drone's motion over the step is taken as the straight segment from its position before to its
position after the step, and the closest approach is the closed-form minimum over s ∈ [0, 1] of
``‖(p_a0 − p_d0) + s ((p_a1 − p_a0) − (p_d1 − p_d0))‖`` (``segment_min_distance``); likewise the
attacker against the fixed target.

- interception: attacker–defender closest approach < 0.12 m → the defender wins;
- target reached: attacker–target closest approach < 0.2 m → the attacker wins; interception wins
  ties (both in one step is an interception);
- crash of a drone (z < 0.1, z > 3, |x| or |y| > 6, a non-finite state) → a win for the other (the
  thesis: a crash "can be considered a win" for the other drone); both crash in the same step → a
  draw. Priority: interception > target reached > crashes (a crash in the step of an interception
  or a target hit is ignored);
- time-out when the step counter reaches ``max_episode_length`` (10 s = 500 policy steps; unlike
  Task 0's IsaacLab ``max_episode_length − 1``) → a draw, **truncated** (not terminated). Wins, losses
  and crashes are terminations. As in Tasks 0 and A, the first training reset randomises the step
  counters in [0, 500) so time-outs do not arrive in lockstep (``randomize_episode_start``; off when
  ``evaluation`` is set, so every evaluated episode is a whole one).

Rewards per agent per policy step (eq. 9–12; every scale in ``CombatConfig``), in ``TERMS`` order:

- ``distance = 15 (1 − tanh(d / c)) · dt``: the defender's ``d = ‖p_d − p_a‖`` with c1 = 2 m, the
  attacker's ``d = ‖p_a − T‖`` with c2 = 3 m (eq. 12 as printed repeats eq. 10's ``‖p_d, p_a‖``; its
  text, "proximity to the goal", is followed here). Distances at the end of the step;
- ``lin_vel = −0.05 ‖v_b‖² · dt``, ``ang_vel = −0.01 ‖ω_b‖² · dt`` (Task 0's penalties);
- ``win = +300`` on the agent's win (interception for the defender, target reached for the attacker,
  or the opponent's lone crash);
- ``loss = −300`` on the opponent's win: by interception or by reaching the target and, with
  ``crash_counts_as_loss`` (the default), by the agent's own lone crash;
- ``crash = −10`` on the agent's own crash (a both-crash draw: −10 each and no ``loss``, neither
  having won).

Terminal (sparse) rewards by outcome, default rule: interception / target reached → winner +300,
loser −300; a lone crash → the other +300, the crasher −300 − 10 = −310; both crash → −10 each;
time-out → 0 each. A lone crash is therefore never better for the crasher than losing the game
(−310 < −300). ``crash_counts_as_loss=False`` is the earlier reading of the thesis's "−10 … and the
other drone gains a positive reward": the crasher gets only −10, so a side about to lose is paid
290 to crash instead (measured with scripted attackers: a defender that cuts its thrust collects
about −10 per episode, one that hovers and loses about −287).

Options for learning to engage (ours, all off by default, so the default game is the thesis's; see
``CombatConfig`` and docs/selfplay.md): ``near = w (1 − tanh(d / s)) · dt``, a sharp term added to eq. 12
for the attacker (d = ‖p_a − T‖, ``attacker_near_weight`` / ``attacker_near_scale``) and to eq. 10 for the
defender (d = ‖p_d − p_a‖, ``defender_near_*``); ``timeout = attacker_timeout_reward`` to the attacker on
a time-out (a training reward only: the outcome stays a draw for codes, flags, tournaments and Elo);
``progress = w (d(t−1) − d(t))``, the distance closed in the step (attacker to T,
``attacker_progress_weight``; defender to the attacker, ``defender_progress_weight``), the progress reward
of Kaufmann et al. 2023, "Champion-level drone racing using deep reinforcement learning";
``guard = w (1 − tanh(d_g / s)) · dt`` for the defender, d_g its distance to the segment from the attacker
to T (``defender_guard_weight`` / ``defender_guard_scale``): the line of attack;
and exploration-reward annealing (Bansal et al. 2018, "Emergent Complexity via Multi-Agent
Competition"): ``distance``, ``lin_vel``, ``ang_vel``, ``near``, ``progress`` and ``guard`` × a factor falling linearly from 1 to
``dense_anneal_floor`` over ``dense_anneal_steps`` env steps (``env_steps``, counted by the env and kept
in ``state_dict``; ``dense_scale()``), the events never scaled. With the options off the reward is the
six thesis terms' sum, bit for bit.

A non-finite drone gets only its ``crash`` (and ``loss``) terms (its dense terms, and the opponent's
terms that depend on its position, are zeroed). Episode sums of every term are in
``info["episode_metrics"]["reward_terms/<agent>/<term>"]``.

Observations (``CombatConfig.observation``):

- ``"state"`` (default, the thesis): every agent, attacker and defender alike, observes the same
  35-value global state of eq. 5 (``STATE_LAYOUT``): the thesis's game is fully observable and "the
  input of each network consists of a flatten state vector", for both actors and both critics.
  The two agents get equal values in two distinct tensors (one agent's in-place edit cannot reach
  the other's). ``obs_layout`` is ``STATE_LAYOUT``.
- ``"egocentric"`` (ours): 21 values (``OBS_LAYOUT``), all from the agent's own point of view:
  own body linear velocity ``R(q)ᵀv`` (3), body angular velocity (3), projected gravity
  ``R(q)ᵀ(0,0,−1)`` (3), own world position (3), opponent position relative to self ``R(q)ᵀ(p_o − p)``
  (3), opponent velocity relative to self ``R(q)ᵀ(v_o − v)`` (3), target relative to self
  ``R(q)ᵀ(T − p)`` (3). ``egocentric_from_state`` computes it from the global state; in either mode
  ``BatchedCombat.egocentric(agent)`` returns the current one.

Global state (35, ``STATE_LAYOUT``, eq. 5 order), also ``state()`` in either mode (a centralised
critic's input): ``p_d, q_d, p_a, q_a, p_t, v_d, ω_d, v_a, ω_a, g_d, g_a`` (quaternions (w, x, y, z),
body → world; v and ω in each drone's body frame as the thesis says, g its projected gravity).

``info`` on steps where an episode ended (absent otherwise, as in ``reciperl.envs.vector``):
``final_obs`` ({agent: [N, D]}, the mode's observation), ``final_state`` ([N, 35]), ``done``,
``episode_return`` ({agent: float64 [N]}), ``episode_length``, ``outcome`` (int64 [N], the
``OUTCOME_*`` codes, ``ONGOING`` where not done) and ``episode_metrics``: the reward terms, the 0/1
flags ``outcome/attacker_win``, ``outcome/defender_win``, ``outcome/interception``,
``outcome/target_reached``, ``outcome/attacker_crash``, ``outcome/defender_crash``, ``outcome/draw``
(crash flags are the crashes that counted, after the priority above) and
``episode/final_distance_to_target``, ``episode/final_separation``. Done envs are auto-reset in the
same step with fresh episodes drawn for them alone (``index_copy`` as in Task A); the other envs are
untouched.

Speed: the step allocates no constants, has no per-env Python loop and synchronises with the host
once (``bool(done.any())``); ~370k env-steps/s at 1024 envs on one CPU thread (benchmarks/drone_envs.py).
Its pure part (dynamics, observations, events, rewards) is one function of tensors,
``BatchedCombat._step_core``; ``CombatConfig(compile=True)`` runs it through ``torch.compile``
(``dynamic=False``, per env instance, the first step compiles), the auto-reset stays eager.

``attacker_controller`` / ``defender_controller`` are scripted baselines and fixed opponents; each
takes either observation (21 egocentric values, or the 35-value state, which it converts with
``egocentric_from_state`` for its own side). ``make_combat_defender`` / ``make_combat_attacker`` wrap
the env as a single-agent ``VecEnv`` for one side against the other side's script
(``FixedOpponentEnv``), or against the policy object their ``opponent`` argument gives; its string form
(``env.opponent=RUN``, ``builtin:NAME``) is resolved above this layer (``opponent_policy``). ``benchmarks/combat_balance.py`` measures outcome rates and returns of the
scripted and random sides against each other.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from reciperl.envs.drones.dynamics import QuadrotorDynamics, QuadrotorParams, QuadrotorState, rotation_matrix_t, to_body_t
from reciperl.envs.drones.hover import hover_controller
from reciperl.envs.drones.quaternion import quat_rotate, quat_rotate_inverse
from reciperl.envs.multiagent import FixedOpponentEnv, Policy
from reciperl.envs.options import resolve_option_value


OBSERVATIONS: tuple[str, ...] = ("state", "egocentric")


@dataclass(frozen=True)
class CombatConfig:
    """1-vs-1 combat task settings (Task B), and the one record of where each constant comes from.

    Each field's comment tags its value **[thesis]** (given by chapter 5 of "Autonomous Drone
    Control: A Reinforcement Learning Approach" (Hansen), eq. 5–12 and their text) or **[ours]**
    (the thesis leaves it open; the reason follows). The drone model, the 50 Hz policy rate and the
    action map are ``QuadrotorParams`` (IsaacLab's Crazyflie, the thesis's eq. 6–8).
    """

    # [thesis] "the input of each network consists of a flatten state vector" (eq. 5, 35 values), for
    # both agents; "egocentric" [ours]: 21 values from the agent's own point of view (OBS_LAYOUT)
    observation: str = "state"
    # [ours] the thesis gives no episode length; IsaacLab's quadcopter task's 10 s, as Tasks 0 and A
    # (500 policy steps at 50 Hz); a time-out is a draw [ours: the thesis names no time-out outcome]
    episode_length_s: float = 10.0
    # [ours] the thesis gives no arena; a 12 m square leaves the attacker's 4–5 m run-in room to
    # swerve around the defender; |x| or |y| beyond it → crash
    arena_xy: float = 6.0
    # [ours] the thesis's crash is an "altitude penalty" without a height: IsaacLab's quadcopter task's
    # z < 0.1 m floor; crash below
    z_min: float = 0.1
    # [ours] a ceiling twice the spawn band's top, so climbing is not a free escape; crash above
    z_max: float = 3.0
    # [ours] the position: mid spawn altitude at the centre; fixed per env [thesis: "the attacker's
    # target remains fixed"]
    target: tuple[float, float, float] = (0.0, 0.0, 1.0)
    # [ours] off by default (the thesis's fixed target); per episode T's x, y += U(−target_xy, target_xy)
    target_xy: float = 0.0
    # [ours] the thesis gives no spawn distances; far enough (> 20 steps at full speed) for the
    # defender to react; horizontal distance from T ~ U(lo, hi)
    attacker_distance: tuple[float, float] = (4.0, 5.0)
    # [ours] the defender starts near what it guards; horizontal distance from T ~ U(lo, hi)
    defender_distance: tuple[float, float] = (0.5, 1.5)
    # [ours] Task 0's goal altitude band; spawn altitudes ~ U(lo, hi)
    spawn_z: tuple[float, float] = (0.5, 1.5)
    # [ours] spawn headings ~ U(−π, π), so no policy can rely on a fixed heading
    random_yaw: bool = True
    # [ours] the thesis gives no radius for "reaches the target point"; about 3 drone radii;
    # attacker's closest approach to T below it → attacker wins
    target_radius: float = 0.2
    # [ours] the thesis's interception is "colliding": two Crazyflie collision radii (2 × 0.06 m)
    # touching; attacker–defender closest approach below it → defender wins
    intercept_radius: float = 0.12
    # [ours] closest approach over the step's segments (at 10 m/s closing, 20 cm per step > 12 cm);
    # False = end-of-step points only
    swept: bool = True
    # [ours] eq. 10 and 12 are r = 1 − tanh(d / c) without a scale; Task 0's (IsaacLab's) 15 per
    # second of flight (times dt), so a whole episode of dense reward (≤ 150) stays below a win (300)
    distance_reward_scale: float = 15.0
    # [ours] c1 of eq. 10 (defender ↔ attacker), "a hyperparameter depending on the size of the
    # environment": 2 m, about half the attacker's spawn distance
    defender_distance_scale: float = 2.0
    # [ours] c2 of eq. 12 (attacker ↔ target), "depending on the distance to the target": 3 m, so the
    # gradient is still felt at the 4–5 m spawn distance
    attacker_distance_scale: float = 3.0
    # [ours, inside the thesis's range] eq. 9/11's velocity penalties are "quite small ranging from
    # −0.01 to −1"; Task 0's weights, per (m/s)² of body linear velocity (times dt)
    lin_vel_reward_scale: float = -0.05
    # [ours, inside the thesis's range] Task 0's weight, per (rad/s)² of body angular velocity (times dt)
    ang_vel_reward_scale: float = -0.01
    # [thesis] r_win = +300, once, to the winner
    win_reward: float = 300.0
    # [thesis] r_pen = −300, once, to the loser of an interception or a target hit (and of its own
    # lone crash when crash_counts_as_loss)
    loss_reward: float = -300.0
    # [thesis] r_alt_pen = −10, once, to a drone that crashes
    crash_reward: float = -10.0
    # [ours, the thesis's reading] a crash "can be considered a win" for the other, so it is a loss
    # for the crasher: it gets loss_reward + crash_reward (−310), never better than losing (−300).
    # False: only crash_reward (−10), the literal reading, under which a losing side is paid to crash.
    # Both crashing in one step is a draw either way (−10 each, no loss: neither won)
    crash_counts_as_loss: bool = True
    # --- options for learning to engage (all off by default: the default game is the one above) ---
    # [ours] weight w of the attacker's sharp near-target term w·(1 − tanh(d_T / s))·dt added to eq. 12
    # (d_T as eq. 12's); eq. 12's c2 = 3 m is too flat near T to pull the attacker into the 0.2 m
    # radius (it settles 0.6 m out); 0 = off (learning-to-engage presets: 15, eq. 12's own weight)
    attacker_near_weight: float = 0.0
    # [ours] scale s (m) of the attacker's near-target term: 4 × target_radius, so the term is sharp
    # inside the last metre and ~0 at the spawn distance
    attacker_near_scale: float = 0.8
    # [ours] weight w of the defender's sharp near-opponent term w·(1 − tanh(d_a / s))·dt added to eq.
    # 10 (d_a the attacker distance of eq. 10); c1 = 2 m pays a shadowing defender almost as much as an
    # intercepting one; 0 = off (learning-to-engage presets: 15, as the attacker's)
    defender_near_weight: float = 0.0
    # [ours] scale s (m) of the defender's near-opponent term: ≈ 4 × intercept_radius (0.48 m), the
    # attacker's 4 × target_radius rule
    defender_near_scale: float = 0.5
    # [ours] weight w (reward per metre) of the attacker's progress term w·(d_T(t−1) − d_T(t)), the
    # distance closed to the target in the step (the progress reward of drone racing: Kaufmann et al.
    # 2023, "Champion-level drone racing using deep reinforcement learning"); unlike eq. 12's level
    # term it pays the approach itself, as much at the spawn as in the last metre, and nothing for a
    # hover; 0 = off
    attacker_progress_weight: float = 0.0
    # [ours] the defender's progress term w·(d_a(t−1) − d_a(t)) on its attacker distance (closing speed
    # on the attacker); 0 = off
    defender_progress_weight: float = 0.0
    # [ours] weight w of the defender's guard term w·(1 − tanh(d_g / s))·dt, d_g its distance to the segment
    # from the attacker to T: it pays standing in the line of attack, where an attacker that flies at
    # its target meets it; 0 = off
    defender_guard_weight: float = 0.0
    # [ours] scale s (m) of the guard term: 2.5 × intercept_radius, sharp where an interception happens
    defender_guard_scale: float = 0.3
    # [ours] added to the attacker's reward on a time-out (training rewards only: a time-out stays a draw
    # for outcome codes, episode_metrics, tournaments and Elo); without it a hover away from the
    # defender costs the attacker nothing; 0 = off (learning-to-engage presets: −300, a loss's penalty)
    attacker_timeout_reward: float = 0.0
    # [ours] exploration-reward annealing (Bansal et al. 2018, "Emergent Complexity via Multi-Agent
    # Competition"): env steps (counted × num_envs since construction) over which the dense terms
    # (distance, velocity and near terms; never the win / loss / crash events) fall linearly from ×1
    # to × dense_anneal_floor; 0 = off. The counter is in state_dict (a resume continues it); fresh
    # (evaluation) envs start at ×1
    dense_anneal_steps: int = 0
    # [ours] the dense terms' final factor, in [0, 1] (0: only the events remain after the horizon)
    dense_anneal_floor: float = 0.0
    # [ours] IsaacLab's convention (Tasks 0, A): first training reset: random step counters in
    # [0, max length) so time-outs do not come in lockstep; off in evaluation
    randomize_episode_start: bool = True
    # implementation only: torch.compile the per-step computation (first step compiles, ~30-60 s)
    compile: bool = False

    def __post_init__(self) -> None:
        if self.observation not in OBSERVATIONS:
            raise ValueError(f"CombatConfig.observation must be one of {', '.join(map(repr, OBSERVATIONS))}, "
                             f"not {self.observation!r}")
        from reciperl.envs.options import check_ranges

        check_ranges(self, {"episode_length_s": "> 0", "arena_xy": "> 0", "target_xy": ">= 0", "target_radius": "> 0",
                            "intercept_radius": "> 0", "defender_distance_scale": "> 0", "attacker_distance_scale": "> 0"},
                     nonneg_intervals=("attacker_distance", "defender_distance", "spawn_z"))
        if self.target_xy + self.attacker_distance[1] > self.arena_xy:
            raise ValueError("target_xy + attacker_distance[1] must be <= arena_xy, or spawns leave the arena")
        if not (self.z_min < self.spawn_z[0] <= self.spawn_z[1] < self.z_max):
            raise ValueError("spawn_z must lie strictly inside (z_min, z_max)")
        for side in AGENTS:
            w, sc = getattr(self, f"{side}_near_weight"), getattr(self, f"{side}_near_scale")
            if not (math.isfinite(sc) and sc > 0):
                raise ValueError(f"CombatConfig.{side}_near_scale must be a distance > 0 m (default "
                                 f"{getattr(CombatConfig, f'{side}_near_scale')}), not {sc!r}")
            if not (math.isfinite(w) and w >= 0):
                raise ValueError(f"CombatConfig.{side}_near_weight must be >= 0 (0 = off; the engage presets use 15), not {w!r}")
            if side == "defender" and not (math.isfinite(self.defender_guard_weight) and self.defender_guard_weight >= 0):
                raise ValueError(f"CombatConfig.defender_guard_weight must be >= 0 (0 = off), not {self.defender_guard_weight!r}")
            if side == "defender" and not (math.isfinite(self.defender_guard_scale) and self.defender_guard_scale > 0):
                raise ValueError(f"CombatConfig.defender_guard_scale must be a distance > 0 m (default 0.3), "
                                 f"not {self.defender_guard_scale!r}")
            pw = getattr(self, f"{side}_progress_weight")
            if not (math.isfinite(pw) and pw >= 0):
                raise ValueError(f"CombatConfig.{side}_progress_weight must be >= 0 reward per metre closed (0 = off), not {pw!r}")
        if not (math.isfinite(self.attacker_timeout_reward) and self.attacker_timeout_reward <= 0):
            raise ValueError(f"CombatConfig.attacker_timeout_reward is a cost: it must be <= 0 (0 = off; the engage presets "
                             f"use -300), not {self.attacker_timeout_reward!r}")
        if self.dense_anneal_steps < 0:
            raise ValueError(f"CombatConfig.dense_anneal_steps must be >= 0 env steps (0 = no annealing), not {self.dense_anneal_steps!r}")
        if not 0.0 <= self.dense_anneal_floor <= 1.0:
            raise ValueError(f"CombatConfig.dense_anneal_floor must lie in [0, 1] (the dense terms' final factor), "
                             f"not {self.dense_anneal_floor!r}")


AGENTS: tuple[str, str] = ("attacker", "defender")
TERMS: tuple[str, ...] = ("distance", "lin_vel", "ang_vel", "win", "loss", "crash", "near", "timeout", "progress", "guard")
#: the rows of ``TERMS`` the exploration annealing scales (``dense_anneal_steps``): distance, velocities, near,
#: progress, guard
_DENSE_ROWS = (0, 1, 2, 6, 8, 9)
_THESIS_TERMS = 6  # the first six are eqs. 9–12; the rest are the options' (zero when off)
OBS_DIM = 21
STATE_DIM = 35

#: ``info["outcome"]`` codes (one per env; valid where ``info["done"]``)
ONGOING = -1
OUTCOME_DRAW_TIMEOUT = 0  # time-out: draw (truncated)
OUTCOME_INTERCEPTION = 1  # defender wins
OUTCOME_TARGET_REACHED = 2  # attacker wins
OUTCOME_ATTACKER_CRASH = 3  # defender wins
OUTCOME_DEFENDER_CRASH = 4  # attacker wins
OUTCOME_BOTH_CRASH = 5  # draw
OUTCOMES: tuple[str, ...] = ("draw_timeout", "interception", "target_reached", "attacker_crash", "defender_crash", "both_crash")

OBS_LAYOUT: dict[str, slice] = {
    "lin_vel_b": slice(0, 3), "ang_vel_b": slice(3, 6), "projected_gravity": slice(6, 9), "pos_w": slice(9, 12),
    "opponent_pos_b": slice(12, 15), "opponent_vel_b": slice(15, 18), "target_b": slice(18, 21),
}
STATE_LAYOUT: dict[str, slice] = {
    "p_d": slice(0, 3), "q_d": slice(3, 7), "p_a": slice(7, 10), "q_a": slice(10, 14), "p_t": slice(14, 17),
    "v_d": slice(17, 20), "w_d": slice(20, 23), "v_a": slice(23, 26), "w_a": slice(26, 29),
    "g_d": slice(29, 32), "g_a": slice(32, 35),
}
_AGENT_SET = frozenset(AGENTS)
_FLAGS = ("attacker_win", "defender_win", "interception", "target_reached", "attacker_crash", "defender_crash", "draw")


def segment_min_distance(r0: Tensor, r1: Tensor, dim: int = -1) -> Tensor:
    """``min over s ∈ [0, 1] of ‖r0 + s (r1 − r0)‖``, closed form; the vectors lie along ``dim``.

    ``r0`` / ``r1`` are one point relative to another at the start / end of a step, both moving on
    straight segments; the minimiser ``s* = −r0·Δ / ‖Δ‖²`` (Δ = r1 − r0) is clamped to [0, 1]; Δ = 0
    gives s* = 0. NaN inputs give NaN (so no event fires on a non-finite state).
    """
    dr = r1 - r0
    s = (-(r0 * dr).sum(dim, keepdim=True) / (dr * dr).sum(dim, keepdim=True).clamp(min=1e-30)).clamp(0.0, 1.0)
    return (r0 + s * dr).square().sum(dim).sqrt()  # not vector_norm: much slower over a non-last dim on CPU


class BatchedCombat:
    """N independent 1-vs-1 combats (attacker vs defender around a target), a dict-of-agents torch env.

    ``drones`` is the stacked ``[2N]`` ``QuadrotorState`` (attackers, then defenders) and ``target``
    the ``[N, 3]`` targets; ``state()`` is the method of the multi-agent protocol (the global state).
    Per-step geometry runs component-major (``[3, 2N]`` rows, long contiguous vectors): with the
    dynamics' ``[2N, 3]`` layout every small op pays for strided, broadcast inner dimensions, and
    this layout is ~6× faster for the observation's rotations. Everything is elementwise (no matmul),
    so each env's numbers are bitwise the same whatever the batch size.

    ``reset_every_step`` (default: on for CUDA, off on the CPU): the auto-reset draws fresh episodes
    for every env at every step and keeps them where an episode ended (``torch.where``), so the step
    never asks the device whether one did (a host sync that would stall a GPU's queue every step);
    ``info`` then holds the episode-end keys at every step. Off, only the finished envs are reset,
    on the steps where some did. The modes play the same episodes until the first reset, then
    different random ones (the fresh-state draws advance the generator at every step in the first).
    """

    def __init__(
        self,
        num_envs: int,
        device: str | torch.device = "cpu",
        params: QuadrotorParams = QuadrotorParams(),
        config: CombatConfig = CombatConfig(),
        dtype: torch.dtype = torch.float32,
    ) -> None:
        self.num_envs = num_envs
        self.device = torch.device(device)
        self.params, self.cfg, self.dtype = params, config, dtype
        self.dyn = QuadrotorDynamics(params, self.device, dtype)
        self.step_dt = params.policy_dt
        self.max_episode_length = int(np.ceil(config.episode_length_s / self.step_dt))
        self.env_id = "reciperl/Combat-v0"
        self.evaluation = False  # VecEnv protocol: evaluation envs skip the random episode start
        self.possible_agents: tuple[str, ...] = AGENTS
        self.agents: tuple[str, ...] = AGENTS  # both always live: an env ends for both at once
        self.observation = config.observation
        self.reset_every_step = self.device.type == "cuda"  # see the class docstring
        self._obs_is_state = config.observation == "state"
        self.obs_dim = STATE_DIM if self._obs_is_state else OBS_DIM
        self.obs_layout = dict(STATE_LAYOUT if self._obs_is_state else OBS_LAYOUT)
        self.state_layout = dict(STATE_LAYOUT)
        # one space object per agent, returned by every call (PettingZoo requires the same object and
        # seeds each agent's space on its own)
        self.observation_spaces: dict[str, gym.Space] = {
            a: gym.spaces.Box(-np.inf, np.inf, (self.obs_dim,), np.float32) for a in AGENTS}
        self.action_spaces: dict[str, gym.Space] = {a: gym.spaces.Box(-1.0, 1.0, (4,), np.float32) for a in AGENTS}
        self.state_space = gym.spaces.Box(-np.inf, np.inf, (STATE_DIM,), np.float32)
        c, n, dev = config, num_envs, self.device

        def const(x: Any) -> Tensor:
            return torch.tensor(x, device=dev, dtype=dtype)

        # constants reused every step and reset (no per-step allocation of them)
        self._target0 = const(c.target)
        # spawn ranges [quantity, agent, 1]: horizontal distance from T, bearing, altitude, half-yaw
        half_yaw = math.pi / 2 if c.random_yaw else 0.0
        lo = ((c.attacker_distance[0], c.defender_distance[0]), (0.0, 0.0), (c.spawn_z[0],) * 2, (-half_yaw,) * 2)
        hi = ((c.attacker_distance[1], c.defender_distance[1]), (2 * math.pi,) * 2, (c.spawn_z[1],) * 2, (half_yaw,) * 2)
        self._spawn_lo = const(lo)[..., None]
        self._spawn_span = const(hi)[..., None] - self._spawn_lo
        self._wrench0 = self.dyn.reset_state(1, device=dev, dtype=dtype).wrench  # [1, 4] hover thrust
        self._inv_c = torch.cat((torch.full((n,), 1.0 / c.attacker_distance_scale, device=dev, dtype=dtype),
                                 torch.full((n,), 1.0 / c.defender_distance_scale, device=dev, dtype=dtype)))
        self._outcome_codes = torch.tensor((OUTCOME_INTERCEPTION, OUTCOME_TARGET_REACHED, OUTCOME_ATTACKER_CRASH,
                                            OUTCOME_DEFENDER_CRASH, OUTCOME_BOTH_CRASH), device=dev)[:, None]
        self._dist_k = c.distance_reward_scale * self.step_dt
        self._lin_k = c.lin_vel_reward_scale * self.step_dt
        self._ang_k = c.ang_vel_reward_scale * self.step_dt
        # the options' terms (both off by default: then the reward is the thesis's six terms' sum, bit for bit)
        self._near_on = c.attacker_near_weight > 0 or c.defender_near_weight > 0
        self._inv_near = torch.cat((torch.full((n,), 1.0 / c.attacker_near_scale, device=dev, dtype=dtype),
                                    torch.full((n,), 1.0 / c.defender_near_scale, device=dev, dtype=dtype)))
        self._near_k = torch.cat((torch.full((n,), c.attacker_near_weight * self.step_dt, device=dev, dtype=dtype),
                                  torch.full((n,), c.defender_near_weight * self.step_dt, device=dev, dtype=dtype)))
        self._timeout_on = c.attacker_timeout_reward != 0
        self._progress_on = c.attacker_progress_weight > 0 or c.defender_progress_weight > 0
        self._guard_on = c.defender_guard_weight > 0
        self._guard_k = c.defender_guard_weight * self.step_dt
        self._progress_k = torch.cat((torch.full((n,), c.attacker_progress_weight, device=dev, dtype=dtype),
                                      torch.full((n,), c.defender_progress_weight, device=dev, dtype=dtype)))
        self._anneal_on = c.dense_anneal_steps > 0
        #: env steps stepped so far (each ``step`` adds ``num_envs``): the annealing's clock, in ``state_dict``
        self.env_steps = 0
        self._dense_scale = torch.ones((), device=dev, dtype=dtype)  # filled in place each step (no allocation)
        self._dense_mask = torch.zeros(len(TERMS), 1, device=dev, dtype=torch.bool)
        self._dense_mask[list(_DENSE_ROWS)] = True
        self.generator = torch.Generator(device=dev)
        self.generator.manual_seed(0)
        self.drones = self.dyn.reset_state(2 * n)
        self.target = self._target0.expand(n, 3).clone()
        self.steps = torch.zeros(n, dtype=torch.long, device=dev)
        self.ep_len = torch.zeros(n, dtype=torch.long, device=dev)
        self.ep_ret = torch.zeros(2 * n, dtype=torch.float64, device=dev)  # attackers then defenders
        self.term_sums = torch.zeros(len(TERMS), 2 * n, dtype=torch.float64, device=dev)  # [term, 2N]
        self._obs_buf = self._observe(self.drones, self.target)[0]
        # the pure per-step computation, compiled per instance when asked (the eager one otherwise)
        self._core = torch.compile(self._step_core, dynamic=False) if config.compile else self._step_core

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> gym.Space:
        return self.observation_spaces[self._check_agent(agent)]

    def action_space(self, agent: str) -> gym.Space:
        return self.action_spaces[self._check_agent(agent)]

    def _check_agent(self, agent: str) -> str:
        if agent not in AGENTS:
            raise ValueError(f"unknown agent {agent!r}; the agents are {', '.join(AGENTS)}")
        return agent

    # ------------------------------------------------------------------ resets
    def _fresh(self, n: int) -> tuple[Tensor, Tensor, Tensor]:
        """``n`` new episodes: stacked ``[2n]`` spawn positions and attitudes (attackers, then defenders), targets ``[n, 3]``.

        The drones start at rest (the callers zero the velocities and reset the actuator wrench).
        One ``[10, n]`` uniform draw: rows 0, 1 shift the target (drawn even when ``target_xy`` is 0,
        so the stream does not depend on the option), rows 2…9 are (distance, bearing, altitude,
        half-yaw) × (attacker, defender), mapped to their ranges by one affine ``lo + span·u``.
        """
        u = torch.rand(10, n, generator=self.generator, device=self.device, dtype=self.dtype)
        target = self._target0.expand(n, 3)
        if self.cfg.target_xy > 0:
            target = target + torch.cat(((2 * u[0:2] - 1) * self.cfg.target_xy, torch.zeros_like(u[:1]))).t()
        v = (self._spawn_lo + self._spawn_span * u[2:].view(4, 2, n)).view(4, 2 * n)
        r, z = v[0], v[2]
        ang = v[1::2]  # bearing, half-yaw
        cos, sin = torch.cos(ang), torch.sin(ang)
        t2 = target.repeat(2, 1)
        pos = torch.stack((t2[:, 0] + r * cos[0], t2[:, 1] + r * sin[0], z), -1)
        zero = torch.zeros_like(z)
        quat = torch.stack((cos[1], zero, zero, sin[1]), -1)  # level, heading 2·half-yaw (quat_from_yaw)
        return pos, quat, target.contiguous()

    def reset(self, seed: int | None = None) -> dict[str, Tensor]:
        if seed is not None:
            self.generator.manual_seed(seed)
        n = self.num_envs
        pos, quat, self.target = self._fresh(n)
        self.drones = self.dyn.reset_state(2 * n, pos=pos, quat=quat, device=self.device, dtype=self.dtype)
        if self.cfg.randomize_episode_start and not self.evaluation:
            self.steps = torch.randint(0, self.max_episode_length, (n,), generator=self.generator, device=self.device)
        else:
            self.steps = torch.zeros(n, dtype=torch.long, device=self.device)
        self.ep_len = torch.zeros_like(self.ep_len)
        self.ep_ret = torch.zeros_like(self.ep_ret)
        self.term_sums = torch.zeros_like(self.term_sums)
        self._obs_buf = self._observe(self.drones, self.target)[0]
        return self._agent_obs(self._obs_buf)

    # ------------------------------------------------------------------ sensing
    @staticmethod
    def _split(x: Tensor) -> dict[str, Tensor]:
        n = x.shape[0] // 2
        return {"attacker": x[:n], "defender": x[n:]}

    def _agent_obs(self, ego: Tensor) -> dict[str, Tensor]:
        """The agents' observations in the configured mode from the stacked egocentric ``[2N, 21]`` of the current drones."""
        if not self._obs_is_state:
            return self._split(ego)
        s = self._global_state(self.drones.pos, self.drones.quat, ego, self.target)
        return {"attacker": s, "defender": s.clone()}  # equal values, distinct tensors

    def egocentric(self, agent: str) -> Tensor:
        """``agent``'s egocentric observation ``[N, 21]`` (``OBS_LAYOUT``) of the current step, in either mode."""
        return self._split(self._obs_buf)[self._check_agent(agent)]

    def _observe(self, s: QuadrotorState, target: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Observations of a stacked ``[2M]`` batch with targets ``[M, 3]``, and geometry for the step.

        Returns ``obs [2M, 21]`` and, component-major, ``obs_t [21, 2M]``, the world positions
        ``pos_t [3, 2M]`` and the end-of-step distances ``d [2M]`` (attackers to their target,
        defenders to their attacker).
        """
        m = target.shape[0]
        x = torch.cat((s.pos.t(), s.lin_vel.t(), s.ang_vel.t(), s.quat.t()))  # [13, 2M]
        pos, vel, ang, q = x[0:3], x[3:6], x[6:9], x[9:13]
        rel = torch.roll(x[0:6], m, 1) - x[0:6]  # the opponent's position and velocity relative to self
        tgt = target.t().repeat(1, 2) - pos
        world = torch.cat((vel, rel, tgt)).view(4, 3, 2 * m)  # v, p_o − p, v_o − v, T − p
        rot = rotation_matrix_t(q)  # R(q) [3 (i), 3 (j), 2M]
        body = to_body_t(rot, world)  # [4, 3, 2M]: R(q)ᵀ world
        obs_t = torch.cat((body[0], ang, -rot[2], pos, body[1:].reshape(9, 2 * m)))  # g_b = R(q)ᵀ(0, 0, −1) = −R[2, :]
        # (a sum over the leading dim: ``vector_norm(dim=0)`` reduces across strides, ~30× slower here)
        d = torch.cat((tgt[:, :m], rel[0:3, m:]), 1).square().sum(0).sqrt()
        return obs_t.t().contiguous(), obs_t, pos, d

    @staticmethod
    def _global_state(pos: Tensor, quat: Tensor, obs: Tensor, target: Tensor) -> Tensor:
        """The thesis's eq. 5: 35 values ``[M, 35]`` from the stacked state and its observations."""
        m = target.shape[0]
        a, d = slice(0, m), slice(m, 2 * m)
        return torch.cat((pos[d], quat[d], pos[a], quat[a], target, obs[d, 0:6], obs[a, 0:6], obs[d, 6:9], obs[a, 6:9]), -1)

    def state(self) -> Tensor:
        """The global state ``[N, 35]`` (``STATE_LAYOUT``) of the current step, for a centralised critic."""
        return self._global_state(self.drones.pos, self.drones.quat, self._obs_buf, self.target)

    # ------------------------------------------------------------------ step
    def _step_core(self, pos: Tensor, lin_vel: Tensor, quat: Tensor, ang_vel: Tensor, wrench: Tensor, target: Tensor,
                   act_attacker: Tensor, act_defender: Tensor, dense_scale: Tensor | None = None) -> tuple[Tensor, ...]:
        """The pure part of ``step`` (tensors in, tensors out; no host sync) on the stacked ``[2N]`` drones: their
        state fields after the step, then the egocentric ``obs [2N, 21]``, ``terms [8, 2N]`` (``TERMS``; the
        ``timeout`` row is 0 here, ``step`` adds it), ``reward [2N]``, ``terminated``, ``intercept``, ``reached``,
        ``crash [2N]`` and ``d_end [2N]``. ``dense_scale``: the annealing factor (0-d; ``None``: the env's own)."""
        c, n = self.cfg, target.shape[0]
        prev = pos.t()
        # both drones in one dynamics call (the action map clamps to [−1, 1])
        s = self.dyn.step(QuadrotorState(pos, lin_vel, quat, ang_vel, wrench), torch.cat((act_attacker, act_defender), 0))
        obs, obs_t, p, d_end = self._observe(s, target)

        # closest approaches over the step: [0] attacker–defender, [1] attacker–target
        tgt_t = target.t()
        r1 = p[:, :n] - torch.stack((p[:, n:], tgt_t))  # [2, 3, N]
        r0 = prev[:, :n] - torch.stack((prev[:, n:], tgt_t)) if c.swept or self._progress_on else None
        if c.swept:
            dmin = segment_min_distance(r0, r1, dim=1)
        else:
            dmin = r1.square().sum(1).sqrt()
        intercept = dmin[0] < c.intercept_radius
        reached = (dmin[1] < c.target_radius) & ~intercept
        decided = intercept | reached
        # crashes of all 2N drones at once; a drone's own observation part (v_b, ω, g, p) is finite
        # exactly when its state is
        own_ok = torch.isfinite(obs_t[:12]).all(0)
        z = p[2]
        crash = ((z < c.z_min) | (z > c.z_max) | (p[:2].abs().amax(0) > c.arena_xy) | ~own_ok) & ~decided.repeat(2)
        own_event = torch.cat((reached, intercept))  # the agent's decisive win (attackers, defenders)
        opp_crash = torch.roll(crash, n, 0)
        win = own_event | (opp_crash & ~crash)  # the opponent's lone crash "can be considered a win"
        loss = torch.roll(own_event, n, 0)
        if c.crash_counts_as_loss:
            loss = loss | (crash & ~opp_crash)  # ... so a lone crash is a loss (both crash: a draw, no loss)
        terminated = decided | crash[:n] | crash[n:]

        # rewards [term, 2N] (TERMS order)
        terms = torch.stack((
            (1 - torch.tanh(d_end * self._inv_c)) * self._dist_k,
            obs_t[0:3].square().sum(0) * self._lin_k,
            obs_t[3:6].square().sum(0) * self._ang_k,
            win.to(self.dtype) * c.win_reward,
            loss.to(self.dtype) * c.loss_reward,
            crash.to(self.dtype) * c.crash_reward,
            # the options' sharp near terms, added to eqs. 12 (attackers: d_T, scale s_a) and 10 (defenders: d_a, s_d)
            (1 - torch.tanh(d_end * self._inv_near)) * self._near_k if self._near_on else torch.zeros_like(d_end),
            torch.zeros_like(d_end),  # timeout: paid in ``step`` (it needs the step counter)
            # progress: the distance closed in the step, attackers to T (r0[1]), defenders to the attacker (r0[0])
            (r0.flip(0).square().sum(1).sqrt().reshape(-1) - d_end) * self._progress_k if self._progress_on
            else torch.zeros_like(d_end),
            self._guard(p, tgt_t, n) if self._guard_on else torch.zeros_like(d_end),
        ))
        terms = torch.nan_to_num(terms, nan=0.0, posinf=0.0, neginf=0.0)  # a non-finite drone: only its crash (and loss) terms
        if self._anneal_on:  # Bansal et al.'s exploration annealing: the dense rows × the factor, events untouched
            scale = self._dense_scale if dense_scale is None else dense_scale
            terms = torch.where(self._dense_mask, terms * scale, terms)
        reward = terms[:_THESIS_TERMS].sum(0)  # eqs. 9–12 (the six rows alone, as before the options: bit for bit)
        if self._near_on:
            reward = reward + terms[6]
        if self._progress_on:
            reward = reward + terms[8]
        if self._guard_on:
            reward = reward + terms[9]
        return s.pos, s.lin_vel, s.quat, s.ang_vel, s.wrench, obs, terms, reward, terminated, intercept, reached, crash, d_end

    def _guard(self, p: Tensor, tgt_t: Tensor, n: int) -> Tensor:
        """The guard term ``[2N]`` (attackers 0): w (1 − tanh(d_g / s)) dt, d_g = the defender's distance to the
        segment from its attacker to T (end-of-step positions ``p [3, 2N]``, targets ``tgt_t [3, N]``)."""
        pa, pd = p[:, :n], p[:, n:]
        ab = tgt_t - pa
        t = ((pd - pa) * ab).sum(0) / ab.square().sum(0).clamp_min(1e-12)
        d_g = (pd - (pa + t.clamp(0.0, 1.0) * ab)).square().sum(0).sqrt()
        g = (1 - torch.tanh(d_g / self.cfg.defender_guard_scale)) * self._guard_k
        return torch.cat((torch.zeros_like(g), g))

    def step(self, actions: dict[str, Tensor]) -> tuple[dict[str, Tensor], dict[str, Tensor], Tensor, Tensor, dict[str, Any]]:
        if actions.keys() != _AGENT_SET:
            raise ValueError(f"step needs one action tensor per agent ({', '.join(AGENTS)}), got {sorted(actions)}")
        n, d = self.num_envs, self.drones
        if self._anneal_on:
            self._dense_scale.fill_(self.dense_scale())
        *x, obs, terms, reward, terminated, intercept, reached, crash, d_end = self._core(
            d.pos, d.lin_vel, d.quat, d.ang_vel, d.wrench, self.target, actions["attacker"], actions["defender"],
            self._dense_scale)
        self.drones = QuadrotorState(*x)
        self.steps += 1
        self.ep_len += 1
        self.env_steps += n
        truncated = (self.steps >= self.max_episode_length) & ~terminated
        if self._timeout_on:  # the attacker's time-out cost: a training reward only (the outcome stays a draw)
            cost = truncated.to(self.dtype) * self.cfg.attacker_timeout_reward
            terms = terms.clone()
            terms[7, :n] = cost
            reward = torch.cat((reward[:n] + cost, reward[n:]))
        self.ep_ret += reward.to(torch.float64)
        self.term_sums += terms.to(torch.float64)
        info: dict[str, Any] = {}
        done = terminated | truncated
        if self.reset_every_step or bool(done.any()):
            info = self._done_info(obs, done, truncated, intercept, reached, crash[:n], crash[n:], d_end)
            obs = self._reset_where(done, obs) if self.reset_every_step else self._reset_done(done, obs)
        self._obs_buf = obs
        return self._agent_obs(obs), self._split(reward), terminated, truncated, info

    def _done_info(self, obs: Tensor, done: Tensor, truncated: Tensor, intercept: Tensor, reached: Tensor,
                   crash_a: Tensor, crash_d: Tensor, d_end: Tensor) -> dict[str, Any]:
        n = self.num_envs
        both = crash_a & crash_d
        lone_a, lone_d = crash_a & ~crash_d, crash_d & ~crash_a
        # the events are mutually exclusive (a time-out is code 0): the code is a dot product
        code = (torch.stack((intercept, reached, lone_a, lone_d, both)) * self._outcome_codes).sum(0)
        outcome = torch.where(done, code, ONGOING)
        flags = torch.stack((reached | lone_d, intercept | lone_a, intercept, reached, crash_a, crash_d,
                             truncated | both)).to(torch.float32)  # _FLAGS order
        # the sums are views: ``_reset_done`` replaces ``ep_ret`` / ``term_sums`` / ``ep_len`` by new tensors
        # (out of place), so the finished episodes' values stay intact without a copy
        sums = self.term_sums
        metrics: dict[str, Tensor] = {}
        for k, a in enumerate(AGENTS):
            for i, t in enumerate(TERMS):
                metrics[f"reward_terms/{a}/{t}"] = sums[i, k * n:(k + 1) * n]
        metrics.update({f"outcome/{f}": flags[i] for i, f in enumerate(_FLAGS)})
        d = torch.nan_to_num(d_end, nan=0.0, posinf=0.0)
        metrics["episode/final_distance_to_target"] = d[:n]
        metrics["episode/final_separation"] = d[n:]
        s = self.drones
        final_state = self._global_state(s.pos, s.quat, obs, self.target)
        final_obs = ({"attacker": final_state.clone(), "defender": final_state.clone()} if self._obs_is_state
                     else self._split(obs))
        return {
            "final_obs": final_obs,
            "final_state": final_state,
            "done": done,
            "episode_return": self._split(self.ep_ret),
            "episode_length": self.ep_len,
            "episode_metrics": metrics,
            "outcome": outcome,
        }

    def _reset_done(self, done: Tensor, obs: Tensor) -> Tensor:
        """Fresh episodes for the done envs only (both of their drones); returns the updated observations."""
        n = self.num_envs
        idx = done.nonzero().squeeze(-1)
        k = int(idx.numel())
        idx2 = torch.cat((idx, idx + n))  # rows of their attackers and defenders
        pos, quat, target = self._fresh(k)
        s = self.drones
        fresh = QuadrotorState(pos, torch.zeros_like(pos), quat, torch.zeros_like(pos), self._wrench0.expand(2 * k, 4))
        self.drones = QuadrotorState(s.pos.index_copy(0, idx2, pos), s.lin_vel.index_fill(0, idx2, 0.0),
                                     s.quat.index_copy(0, idx2, quat), s.ang_vel.index_fill(0, idx2, 0.0),
                                     s.wrench.index_copy(0, idx2, fresh.wrench))
        self.target = self.target.index_copy(0, idx, target)
        self._clear_counters(done)
        return obs.index_copy(0, idx2, self._observe(fresh, target)[0])

    def _clear_counters(self, done: Tensor) -> None:
        """Zero the finished envs' step and episode counters (out of place: ``_done_info``'s views stay intact)."""
        self.steps = torch.where(done, 0, self.steps)
        self.ep_len = torch.where(done, 0, self.ep_len)
        done2 = done.repeat(2)
        self.ep_ret = torch.where(done2, 0.0, self.ep_ret)
        self.term_sums = torch.where(done2, 0.0, self.term_sums)

    def _reset_where(self, done: Tensor, obs: Tensor) -> Tensor:
        """Fresh episodes drawn for every env, kept where ``done`` (``reset_every_step``: no host sync)."""
        n = self.num_envs
        pos, quat, target = self._fresh(n)
        s = self.drones
        done2 = done.repeat(2)
        keep = done2[:, None]
        wrench0 = self._wrench0.expand(2 * n, 4)
        fresh = QuadrotorState(pos, torch.zeros_like(pos), quat, torch.zeros_like(pos), wrench0)
        self.drones = QuadrotorState(torch.where(keep, pos, s.pos), torch.where(keep, 0.0, s.lin_vel),
                                     torch.where(keep, quat, s.quat), torch.where(keep, 0.0, s.ang_vel),
                                     torch.where(keep, wrench0, s.wrench))
        self.target = torch.where(done[:, None], target, self.target)
        self._clear_counters(done)
        return torch.where(keep, self._observe(fresh, target)[0], obs)

    def dense_scale(self, env_steps: int | None = None) -> float:
        """The exploration annealing's factor on the dense terms after ``env_steps`` (default: this env's count).

        Linear from 1 at 0 env steps to ``dense_anneal_floor`` at ``dense_anneal_steps``, then constant
        (Bansal et al. 2018, "Emergent Complexity via Multi-Agent Competition"); 1 when annealing is off.
        """
        c = self.cfg
        if c.dense_anneal_steps <= 0:
            return 1.0
        t = self.env_steps if env_steps is None else env_steps
        return 1.0 - (1.0 - c.dense_anneal_floor) * min(t / c.dense_anneal_steps, 1.0)

    # ------------------------------------------------------------------ protocol rest
    def state_dict(self) -> dict[str, Any]:
        t = {"state": self.drones.as_tensor(), "target": self.target, "steps": self.steps, "ep_len": self.ep_len,
             "ep_ret": self.ep_ret, "term_sums": self.term_sums, "obs": self._obs_buf}
        # clones: on CPU ``.cpu()`` is the same tensor, and the counters are updated in place
        return {"supported": True, **{k: v.detach().cpu().clone() for k, v in t.items()},
                "generator": self.generator.get_state(), "env_steps": self.env_steps}

    def load_state_dict(self, sd: dict[str, Any]) -> bool:
        self.drones = QuadrotorState.from_tensor(sd["state"].to(self.device))
        self.target = sd["target"].to(self.device).clone()
        self.steps, self.ep_len = sd["steps"].to(self.device).clone(), sd["ep_len"].to(self.device).clone()
        self.ep_ret, self.term_sums = sd["ep_ret"].to(self.device).clone(), sd["term_sums"].to(self.device).clone()
        if self.term_sums.shape[0] < len(TERMS):  # a checkpoint from before the near / timeout terms: they summed 0
            pad = self.term_sums.new_zeros(len(TERMS) - self.term_sums.shape[0], self.term_sums.shape[1])
            self.term_sums = torch.cat((self.term_sums, pad))
        self.env_steps = int(sd.get("env_steps", 0))  # the annealing's clock (0 in checkpoints from before it)
        self._obs_buf = sd["obs"].to(self.device).clone()
        self.generator.set_state(sd["generator"])
        return True

    def render(self, index: int = 0) -> np.ndarray:
        return self.render_state(self.state()[index])

    def render_state(self, state: Tensor | np.ndarray) -> np.ndarray:
        """Draw one env from its 35-value global state (also a finished episode's ``final_state`` row)."""
        from reciperl.envs.drones.render import draw_combat

        x = np.asarray(state.detach().cpu() if isinstance(state, Tensor) else state, dtype=np.float64)
        L = STATE_LAYOUT
        c = self.cfg
        return draw_combat(x[L["p_a"]], x[L["q_a"]], x[L["p_d"]], x[L["q_d"]], x[L["p_t"]], half_width=c.arena_xy,
                           z_max=c.z_max, z_min=c.z_min, target_radius=c.target_radius)

    def close(self) -> None:
        pass


# ---------------------------------------------------------------------------------- egocentric view
def egocentric_from_state(state: Tensor, agent: str) -> Tensor:
    """``agent``'s egocentric observation ``[..., 21]`` (``OBS_LAYOUT``) from global states ``[..., 35]`` (``STATE_LAYOUT``).

    Everything the egocentric view holds is in the thesis's eq. 5 state: the own body-frame
    velocities and projected gravity are copied, the relative vectors rotated into the own body
    frame, ``R(q)ᵀ(p_o − p)``, ``R(q)ᵀ(R(q_o) v_o,b − R(q) v_b) = R(q)ᵀ R(q_o) v_o,b − v_b`` and
    ``R(q)ᵀ(T − p)``. Equal to the env's own egocentric observation up to float rounding (the env
    rotates with a rotation matrix, this with quaternions).
    """
    if agent not in _AGENT_SET:
        raise ValueError(f"unknown agent {agent!r}; the agents are {', '.join(AGENTS)}")
    if state.shape[-1] != STATE_DIM:
        raise ValueError(f"egocentric_from_state needs the {STATE_DIM}-value global state (STATE_LAYOUT), "
                         f"got {state.shape[-1]} values per row")
    L = STATE_LAYOUT
    me, other = ("a", "d") if agent == "attacker" else ("d", "a")
    p, q, v, w, g = (state[..., L[f"{k}_{me}"]] for k in ("p", "q", "v", "w", "g"))
    p_o, q_o, v_o = (state[..., L[f"{k}_{other}"]] for k in ("p", "q", "v"))
    opp_vel_b = quat_rotate_inverse(q, quat_rotate(q_o, v_o)) - v
    return torch.cat((v, w, g, p, quat_rotate_inverse(q, p_o - p), opp_vel_b, quat_rotate_inverse(q, state[..., L["p_t"]] - p)), -1)


def _egocentric_input(obs: Tensor, agent: str) -> Tensor:
    """A scripted side's input: the egocentric observation as given, or computed from the global state."""
    d = obs.shape[-1]
    if d == OBS_DIM:
        return obs
    if d == STATE_DIM:
        return egocentric_from_state(obs, agent)
    raise ValueError(f"the scripted {agent} takes the {OBS_DIM}-value egocentric observation or the {STATE_DIM}-value "
                     f"global state, got {d} values per row")


# ---------------------------------------------------------------------------------- scripted sides
def attacker_controller(obs: Tensor, params: QuadrotorParams = QuadrotorParams(), max_lateral: float = 6.0) -> Tensor:
    """Fly straight at the target: Task 0's ``hover_controller`` with the target as its goal.

    ``obs`` is the attacker's egocentric observation ``[N, 21]`` or the global state ``[N, 35]``
    (either observation mode). The 12-value controller input ``[v_b, ω_b, g_b, goal_b]`` is the
    egocentric observation's first nine values and ``target_b``; ``max_lateral`` is raised from 4 to
    6 m/s² for a faster run in.
    """
    obs = _egocentric_input(obs, "attacker")
    return hover_controller(torch.cat((obs[:, 0:9], obs[:, 18:21]), -1), params, max_lateral=max_lateral)


def defender_controller(obs: Tensor, params: QuadrotorParams = QuadrotorParams(), kp: float = 3.0, kd: float = 2.5,
                        max_lateral: float = 10.0) -> Tensor:
    """Pursue the attacker: ``hover_controller`` on the attacker's position *relative* to self.

    The goal is ``opponent_pos_b`` and the damped velocity is the own velocity relative to the
    attacker (``−opponent_vel_b``), so the PD law ``kp·e − kd·(v − v_o)`` drives the relative position
    and velocity to zero together: a pursuit that matches a steadily moving attacker's velocity
    instead of lagging behind it. ``max_lateral`` 10 m/s² for aggressive flight (tilt ≈ 45°).
    ``obs`` is the defender's egocentric observation ``[N, 21]`` or the global state ``[N, 35]``.
    """
    obs = _egocentric_input(obs, "defender")
    x = torch.cat((-obs[:, 15:18], obs[:, 3:9], obs[:, 12:15]), -1)
    return hover_controller(x, params, kp=kp, kd=kd, max_lateral=max_lateral)


def balanced_defender_controller(obs: Tensor, params: QuadrotorParams = QuadrotorParams()) -> Tensor:
    """``defender_controller`` with the attacker script's 6 m/s² lateral limit (instead of 10): a pursuer no
    more agile than ``attacker_controller``, for an attacker to learn against before the full script."""
    return defender_controller(obs, params, max_lateral=6.0)


def hover_in_place_controller(obs: Tensor, side: str, params: QuadrotorParams = QuadrotorParams()) -> Tensor:
    """``side`` hovering where it is: ``hover_controller`` with its own position as the goal (goal_b = 0).

    The PD law is then pure velocity damping plus gravity compensation. Drones spawn level and at rest
    and nothing in the game pushes them, so a side flown by it holds its spawn position for the whole
    episode (a motionless opponent). ``obs``: ``side``'s egocentric observation ``[N, 21]`` or the
    global state ``[N, 35]`` (which is why the side must be named: the state holds both drones).
    """
    obs = _egocentric_input(obs, side)
    return hover_controller(torch.cat((obs[:, 0:9], torch.zeros_like(obs[:, 0:3])), -1), params)


# ---------------------------------------------------------------------------------- registration
COMBAT_DEFENDER_ID = "reciperl/CombatDefender-v0"
COMBAT_ATTACKER_ID = "reciperl/CombatAttacker-v0"


#: the ``opponent`` option's default: the other side's scripted controller
SCRIPTED_OPPONENT = "scripted"


def opponent_policy(spec: str | os.PathLike[str] | Policy | None, side: str, env: "BatchedCombat") -> Policy:
    """The fixed ``side`` player of a single-agent combat view, from the ``opponent`` argument.

    ``spec``: ``None`` or ``"scripted"`` (``attacker_controller`` / ``defender_controller``); a policy
    object (any callable ``obs -> actions``, e.g. :class:`reciperl.policies.TrainedPolicy`), used as
    given; or a string (or path) naming one: ``builtin:NAME``, a checkpoint (``.pt``), a run directory,
    or a population / self-play run directory (its latest member). The built-in names
    (``env.opponent=builtin:NAME``): ``combat-attacker`` (the attacker script), ``combat-defender``
    (the defender script), ``combat-defender-balanced`` (the defender script at the attacker's 6 m/s²
    lateral limit), ``combat-hover`` (either side, hovering at its spawn); an unknown one is refused
    in one line listing them. Strings are resolved by the
    ``opponent`` option resolver (:func:`reciperl.envs.options.resolve_option_value`), which
    ``reciperl.selfplay.opponent_spec.resolve_opponent`` fills: loading checkpoints and populations is
    self-play code, which this layer does not import.
    """
    if spec is None or spec == SCRIPTED_OPPONENT:
        return attacker_controller if side == "attacker" else defender_controller
    if isinstance(spec, (str, os.PathLike)):
        return resolve_option_value("opponent", os.fspath(spec), side=side, env=env)
    if callable(spec):
        return spec
    raise TypeError(f"opponent must be a policy (a callable obs -> actions), None or a string naming one, "
                    f"not a {type(spec).__name__}")


def make_combat_defender(n: int, device: str | torch.device = "cpu", config: CombatConfig = CombatConfig(),
                         opponent: str | Policy | None = SCRIPTED_OPPONENT):  # noqa: ANN201
    """The defender learns against a fixed attacker (a single-agent ``VecEnv``): by default the scripted
    ``attacker_controller``; ``opponent`` is a trained attacker instead, a policy object or the string
    naming one (see ``opponent_policy``: e.g. a self-play run, to train a best response to its final attacker).

    Both observe ``config.observation`` (the 35-value global state by default); the script converts
    the state to its own egocentric view (``egocentric_from_state``).
    """
    env = BatchedCombat(n, device=device, config=config)
    return FixedOpponentEnv(env, "defender", opponent_policy(opponent, "attacker", env), env_id=COMBAT_DEFENDER_ID)


def make_combat_attacker(n: int, device: str | torch.device = "cpu", config: CombatConfig = CombatConfig(),
                         opponent: str | Policy | None = SCRIPTED_OPPONENT):  # noqa: ANN201
    """The attacker learns against a fixed defender: the scripted ``defender_controller`` by default, or
    the trained defender ``opponent`` is or names (a best response to it; observations as in ``make_combat_defender``)."""
    env = BatchedCombat(n, device=device, config=config)
    return FixedOpponentEnv(env, "attacker", opponent_policy(opponent, "defender", env), env_id=COMBAT_ATTACKER_ID)


# ``reciperl.train(recipe, env=make_combat_defender)`` takes these as VecEnv factories (learn.runner.env_factory)
make_combat_defender.__reciperl_vec__ = True  # type: ignore[attr-defined]
make_combat_attacker.__reciperl_vec__ = True  # type: ignore[attr-defined]


def make_combat_defender_view(render_mode: str | None = None) -> gym.Env:
    """Single-env Gymnasium view of ``CombatDefender`` (no random episode start: that is for batched training)."""
    from reciperl.envs.native.gym_view import SingleEnvView

    return SingleEnvView(lambda n: make_combat_defender(n, config=CombatConfig(randomize_episode_start=False)), render_mode)


def make_combat_attacker_view(render_mode: str | None = None) -> gym.Env:
    """Single-env Gymnasium view of ``CombatAttacker``."""
    from reciperl.envs.native.gym_view import SingleEnvView

    return SingleEnvView(lambda n: make_combat_attacker(n, config=CombatConfig(randomize_episode_start=False)), render_mode)
