"""Task A: navigation among spikes, batched on torch.

The task of chapter 4 of the thesis *Autonomous Drone Control: A Reinforcement Learning Approach*
(Hansen). The arena, spike and spawn numbers are ours: the thesis says only "randomly spaced".

Arena per env x ∈ [−5, 5], y ∈ [−3.5, 3.5], z ∈ [0, 2] with ``num_spikes`` vertical infinite cylinders,
centres U(x ∈ [−2.5, 2.5], y ∈ [−3, 3]), radii U(0.05, 0.15), rejection-sampled (``spike_tries``
candidates per spike, the first valid one kept; none valid → parked far outside) so that each spike's
*surface* is ≥ 0.5 m (horizontally) from the start and the goal. Start (−4, U(−2, 2), U(0.5, 1.5)), goal
(+4, U(−2, 2), U(0.5, 1.5)), random yaw U(−π, π), level, at rest.

Terrain (``NavConfig.terrain``):

- ``"per_episode"`` (default): every reset draws the env a new field, against that episode's start and
  goal, from the env's generator (``reset(seed)``): every episode is an unseen field.
- ``"fixed"``: each env's field is drawn once, at construction, and kept by every reset (OmniDrones
  builds its terrain once); starts, goals and headings are still drawn per episode. Env ``i``'s field
  depends only on ``(terrain_seed, i)`` (a CPU generator seeded by ``SeedSequence([terrain_seed, i])``:
  the same on every device and for every env count, so an evaluation copy with fewer envs flies the
  first fields of training); the reset seed does not change it. Since the start and goal of later
  episodes are not known when the field is drawn, each spike keeps the clearance from the whole start
  segment ``{start_x} × start_goal_y`` and goal segment ``{goal_x} × start_goal_y`` (its surface ≥ 0.5 m
  from the nearest point of each), so every start and goal drawn later respects the rule; with the
  default spike box (|x| ≤ 2.5, ≥ 1.35 m from both segments) this rejects nothing. ``terrain_seed``
  (default 0) picks the fields: another seed gives fields the policy never saw (evaluation on unseen
  terrain). ``state_dict`` carries the fields (``terrain_xy``, ``terrain_r``), so a resume keeps them
  exactly, whatever ``terrain_seed`` the resuming env was built with.

Observation (``BatchedNav.obs_layout`` names the slices; ``base`` is the base block, before the sensor):

- ``NavConfig.observation="thesis"`` (default; the thesis's eq. 4.2, ``O = {p_d^w, q_d^w, p_t^w, v_d^w,
  ω_d^w, g_d^b, o_d}``), 19 values: ``position`` (3, world ``p``), ``quaternion`` (4, ``q`` (w, x, y, z),
  body → world), ``target`` (3, the goal's world position), ``lin_vel_w`` (3, world linear velocity
  ``v``), ``ang_vel_w`` (3, world angular velocity ``R(q) ω_b``), ``projected_gravity`` (3, body frame
  ``R(q)ᵀ(0, 0, −1)``), then the sensor block. The thesis presets train on it.
- ``"compact"`` (ours, the observation before this one), 15 values in the body frame: ``lin_vel_b``
  (``R(q)ᵀ v``), ``ang_vel_b`` (``ω_b``), ``projected_gravity``, ``goal_b`` (``R(q)ᵀ(goal − p)``) —
  Task 0's 12 — then ``position`` (world ``p``: where the ground, ceiling and arena edges are). Projected
  gravity gives the tilt (roll and pitch), not the yaw, and every other value is body-frame or
  yaw-free, so the heading is not observed here (at best inferred, from the body-frame goal and the
  known goal line); the thesis's observation adds the quaternion, which carries it.

The sensor block (``obs``; the env id fixes it):

- ``obs="privileged"`` (``reciperl/NavSpikes-v0``; called ``"state"`` before, renamed because "state" now
  means the global simulator state alone; ``obs="state"`` is a ``ValueError`` saying so): ``spikes``, the
  ``obs_spikes`` nearest spikes (by surface distance), each ``(dx, dy, r)`` with ``(dx, dy)`` the spike
  centre relative to the drone in the *body-yaw* frame (world xy rotated by −yaw; x ahead, y left),
  nearest first: ``base + 3·obs_spikes`` values.
- ``obs="privileged_lidar"`` (``reciperl/NavSpikesDistill-v0``): both, for teacher–student
  distillation: ``spikes`` then ``lidar``, with the group ``privileged`` = base + spikes (exactly the
  ``obs="privileged"`` observation: a teacher trained there reads it unchanged) and ``base`` + ``lidar``
  for a LiDAR student (``network.actor_obs: [base, lidar]``, ``imitation.expert_obs: privileged``).
- ``obs="lidar"``: ``lidar`` (144): ``base + 144`` values, flat (the runner's MLP wants one Box).
  The LiDAR lives in the body-yaw frame (level, heading with the drone; roll and pitch ignored, like
  IsaacLab's ``attach_yaw_only`` ray caster), origin at the drone's centre. Ray ``(i, j)``: azimuth
  ``az_i = 10°·i`` (i = 0..35) counter-clockwise from the heading (i = 9 points left, body +y), elevation
  ``el_j ∈ (−10°, 0°, 10°, 20°)`` (j = 0..3), positive up. The flat block is **azimuth-major**: element
  ``4·i + j``; ``BatchedNav.lidar_view(obs)`` returns the structured ``[N, 1, 36, 4]`` (channel,
  azimuth, elevation). Value ``range − distance`` clipped to [0, range] (0 = nothing within 4 m).
  It sees the **terrain only**, the spikes and the ground z = 0, as IsaacLab's ray casters do (they
  cast against the terrain mesh); options: the ceiling z = z_max (``lidar_ceiling``) and the target, a
  sphere of radius ``success_radius`` (``lidar_target``), both off by default.
  Culling (``lidar_cull``): ``"exact"`` (default) casts every spike. A range prefilter (drop the spikes
  whose surface is farther than the range: a ray travels at most ``range`` horizontally within range,
  so none can reach them) would be exact too, but with a fixed-shape batch it could only drop the
  spikes out of range of *every* env, and the spike box's half-diagonal (3.9 m) is under the range, so
  from its middle every spike is within reach (measured at 1024 envs spread over the arena: 11.3 spikes
  in range on average, 20 for some env): it saves nothing and is not done. ``"nearest"`` casts the
  ``lidar_cull_k`` (12) nearest by surface distance only: exact for every ray whose first hit is nearer
  than the first culled spike, wrong beyond. Measured against the exact cast (terrain-only LiDAR,
  4096 states per draw, positions uniform in the box, random headings, per-episode fields, mean of 3
  draws): over the whole arena 1.0 % of the rays differ and 24.7 % of the envs have at least one wrong
  ray; with the drone among the spikes (x ∈ [−2.5, 2.5]) 1.9 % of the rays, 45.6 % of the envs; wrong
  rays are off by up to 2.4 m. Speed (1024 envs, one CPU thread, eager ``step``, best of several runs
  on a shared 2-core machine): 71k–98k env steps/s exact, 106k–113k nearest-12 (the cast of 20
  spikes is ~1.2× that of 12 plus the sort); the previous default (nearest-12 with the ceiling and the
  target sphere) 62k–70k.
- ``obs="camera"``: ``camera``, an RGB image (``reciperl.envs.drones.camera``: pinhole, 90° horizontal
  FOV, looking along body +x, image up = body +z (row 0 the top), column 0 = the left, body +y side;
  spikes (culled to the ``camera_cull_k`` nearest, by default all 20), checkerboard ground, target
  sphere, sky, fog; no ceiling) as **float32 in [0, 1], channel-first ``(3, H, W)`` flattened**
  (element ``base + c·H·W + i·W + j``): ``base + 3·80·80`` values in one flat Box (bounded [0, 1] on the
  image), the uint8 image being ``round(255·x)``. ``camera_stabilised`` (default) keeps the camera
  level, turning with the heading only like the LiDAR (the fast path); ``False`` mounts it rigidly
  (roll and pitch tilt the image). ``camera_view(obs)`` → ``[N, 3, H, W]``, ``camera_rgb(i)`` → uint8
  ``[H, W, 3]``.

Image-like blocks: ``BatchedNav.obs_shapes[name]`` is the structured shape of ``obs[:, obs_layout[name]]``
(``{"lidar": (1, 36, 4)}``, ``{"camera": (3, 80, 80)}``, ``{}`` for ``"privileged"``), so a policy encoder
takes ``obs[:, obs_layout[name]].reshape(N, *obs_shapes[name])``. ``BASE_LAYOUTS`` lists the base blocks
per observation, ``BASE_DIMS`` their sizes (19 and 15), ``BatchedNav.base_dim`` the env's own.
``BatchedNav.obs_periodic[name]`` lists the axes of a block that wrap around (``{"lidar": (1,)}``: the
azimuths), which a CNN pads circularly.

Reward per policy step (the thesis's eq. 4.5–4.6: ``r = r_distance − r_lin_vel − r_ang_vel``; it leaves
the scales open — "c_1 depends on the size of the environment", penalties "from −0.01 to −1" — so
Task 0's scales are reused): ``[15 (1 − tanh(d / c1)) − 0.05 ‖v_b‖² − 0.01 ‖ω_b‖²] · dt`` with
``d = ‖goal − p‖`` and **c1 = 5.0 m**, plus a second, sharp distance term ``15 (1 − tanh(d / 0.8)) · dt``
(``distance_near``, Task 0's scale), ``crash_penalty`` (−10 default, 0 for parity) on the step of a
crash, ``success_bonus`` (0 default) on the step the goal is first reached, and (ours, off by
default) ``progress_reward_scale`` w: ``w (d(t−1) − d(t))``, the distance closed in the step
(``progress``); (ours, off by default) a curriculum on the crash penalty, linear from ``crash_penalty``
to ``crash_penalty_final`` over ``crash_penalty_ramp_steps`` env steps from ``crash_penalty_ramp_start``
(:meth:`BatchedNav.crash_penalty_at`). Why two scales
(BENCHMARKS.md, LiDAR navigation): the drone starts 8 m from the goal; with Task 0's 0.8 m (or 3 m)
alone the distance term there is < 1 % of its maximum and PPO settles on hovering at the start
(measured: mean final distance 7.7 m after 2 M steps with 3 m); with 5 m alone it flies across but
stops ≈ 0.5 m short (5 % success: 1 − tanh(d/5) is nearly flat near the goal); with both, 45–73 %
success over three seeds at 1e7 steps (all measured with the compact observation, separate actor and
critic and the previous LiDAR: ceiling, target, nearest-12 culling). Each term's episode sum is in
``info["episode_metrics"]["reward_terms/<term>"]`` (terms ``lin_vel``, ``ang_vel``,
``distance_to_goal``, ``distance_near``, ``crash``, ``success``, ``progress``), with ``episode/success``,
``episode/crash`` (0/1) and ``episode/final_distance_to_goal``.

Terminations: z < 0.1, z > 2.0, spike collision ``‖p_xy − c_xy‖ < r + 0.06``,
leaving the arena's xy box, a non-finite state — all crashes, ``episode/crash = 1``. Success,
``d < success_radius`` (0.3 m) at any step of the episode without a crash on that step, is recorded
(``episode/success = 1``) and the flight goes on: the distance reward keeps paying for staying at the
goal. Ending the episode there instead (``terminate_on_success``) would cut off that positive per-step
reward, so with no large ``success_bonus`` the best policy would hover just outside the radius.
Truncation (not terminated) when the step counter reaches ``max_episode_length − 1`` as in Task 0 /
IsaacLab (499 of 500 policy steps); the first training reset randomises the step counters
(``evaluation`` off).

Auto-reset in the same step (``info["final_obs"]`` etc. as in Task 0). The done envs get fresh
episodes drawn for them alone (``_fresh(done indices)`` then ``index_copy``), not a whole-batch draw blended
with ``torch.where`` as in Task 0: the spike field's rejection sampling (``num_spikes × spike_tries``
candidates per env) would otherwise dominate the step at 1024 envs (``terrain="fixed"`` draws no spikes at
a reset: the envs' own fields are copied back, undoing any change made to ``spike_xy`` meanwhile).
``bool(done.any())`` has already synchronised, so the data-dependent size costs nothing more there.

``reset_every_step`` (default: on for CUDA, off on the CPU): the auto-reset draws fresh episodes (spike
fields included) for every env at every step, observes them, and keeps them where an episode ended
(``torch.where``), so the step never asks the device whether one did (a host sync that would stall a
GPU's queue every step); ``info`` then holds the episode-end keys at every step. The price is a second
observation (LiDAR cast or camera image) and a spike-field draw of the whole batch per step, work a GPU
does in parallel where the CPU would do it serially. The modes play the same episodes until the first
reset, then different random ones (the draws advance the generator at every step in the first).

Speed: the pure per-step computation (dynamics, collision checks, observation incl. the LiDAR cast,
rewards, terminations) is one function of tensors, ``BatchedNav._step_core``, used by both paths;
``NavConfig(compile=True)`` runs it through ``torch.compile`` (``dynamic=False``, one compiled callable per
env instance, the first step compiles; the camera image and the auto-reset stay eager). The drone–spike
surface distances are computed once per step, component-wise (``spike_surface_distances``), for the
collision check and the post-step observation's nearest spikes (``nearest_k_indices``: nearest first,
exact ties by index); the LiDAR casts the spikes env-innermost in cache-sized chunks
(``ray_vertical_cylinders_envs``) and the planes per elevation only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from reciperl.envs.drones.camera import PinholeCamera, camera_strip, to_uint8
from reciperl.envs.drones.dynamics import (
    QuadrotorDynamics,
    QuadrotorParams,
    QuadrotorState,
    body_observation,
    heading_cos_sin,
    rotation_matrix_t,
)
from reciperl.envs.drones.hover import goal_reward_terms
from reciperl.envs.drones.quaternion import quat_from_yaw, yaw_from_quat
from reciperl.envs.drones.raycast import (
    heading_rotate,
    lidar_directions,
    nearest_k_indices,
    nearest_k_spikes,
    ray_horizontal_plane,
    ray_spheres,
    ray_vertical_cylinders,
    ray_vertical_cylinders_envs,
    spike_surface_distances,
    yaw_rotate,
)


OBSERVATIONS = ("thesis", "compact", "thesis_goal")
TERRAINS = ("per_episode", "fixed")
LIDAR_CULLS = ("exact", "nearest")


@dataclass(frozen=True)
class NavConfig:
    """Spike-navigation task settings (Task A).

    Defaults: the thesis's eq. 4.2 observation (``observation="thesis"``; ``"compact"`` is our body-frame
    one), a new spike field every episode (``terrain="per_episode"``; ``"fixed"`` keeps one per env,
    chosen by ``terrain_seed``), a terrain-only LiDAR (no ceiling, no target) cast exactly against every
    spike (``lidar_cull="exact"``; ``"nearest"`` is the approximate k-nearest cull). The module docstring
    describes each.
    """

    episode_length_s: float = 10.0  # seconds per episode (500 policy steps at 50 Hz)
    arena_x: tuple[float, float] = (-5.0, 5.0)  # m, leave → crash
    arena_y: tuple[float, float] = (-3.5, 3.5)
    z_min: float = 0.1  # m, terminate below
    z_max: float = 2.0  # m, terminate above (also the ceiling plane the LiDAR sees)
    num_spikes: int = 20
    spike_x: tuple[float, float] = (-2.5, 2.5)  # spike centres ~ U(spike_x) × U(spike_y)
    spike_y: tuple[float, float] = (-3.0, 3.0)
    spike_radius: tuple[float, float] = (0.05, 0.15)  # ~ U(lo, hi)
    spike_clearance: float = 0.5  # m, spike surface ≥ this far (xy) from start and goal
    spike_tries: int = 8  # rejection-sampling candidates per spike; none valid → parked far outside
    drone_radius: float = 0.06  # m, collision radius
    start_x: float = -4.0
    goal_x: float = 4.0
    start_goal_y: tuple[float, float] = (-2.0, 2.0)  # start and goal y ~ U(lo, hi)
    start_goal_z: tuple[float, float] = (0.5, 1.5)  # start and goal z ~ U(lo, hi)
    random_yaw: bool = True  # start heading ~ U(−π, π)
    success_radius: float = 0.3  # m, ‖goal − p‖ below it → success (recorded; terminal only with terminate_on_success)
    terminate_on_success: bool = False  # end the episode on success (the thesis defines no success termination)
    lin_vel_reward_scale: float = -0.05  # per (m/s)² of body linear velocity (Task 0)
    ang_vel_reward_scale: float = -0.01  # per (rad/s)² of body angular velocity (Task 0)
    distance_to_goal_reward_scale: float = 15.0  # times 1 − tanh(d / distance_scale) (Task 0)
    distance_scale: float = 5.0  # m, c1 of the thesis's eq. 4.6 (Task 0 uses 0.8 over a 2 m box; see the docstring)
    near_distance_reward_scale: float = 15.0  # times 1 − tanh(d / near_distance_scale): precision at the goal (0 = off)
    near_distance_scale: float = 0.8  # m, the sharp distance term's length scale (Task 0's)
    crash_penalty: float = -10.0  # once, on the crash step (0 for parity)
    success_bonus: float = 0.0  # once, on the step the goal is first reached
    # [ours] reward per metre closed to the goal in the step, w·(d(t−1) − d(t)) (the progress reward of drone
    # racing: Kaufmann et al. 2023, "Champion-level drone racing using deep reinforcement learning"): it pays
    # the approach at the start, 8 m out, as much as in the last metre; 0 = off (the thesis)
    progress_reward_scale: float = 0.0
    # [ours] a curriculum on the crash penalty: linear from crash_penalty at crash_penalty_ramp_start env steps
    # to crash_penalty_final crash_penalty_ramp_steps later, then constant (0 steps = off). A small penalty
    # first lets the policy learn to fly across; a larger one later makes a careful flight worth more
    # than a fast gamble (benchmarks/nav_gamble.py). The clock is this env's own step count (in state_dict)
    crash_penalty_final: float = -10.0
    crash_penalty_ramp_start: int = 0
    crash_penalty_ramp_steps: int = 0
    observation: str = "thesis"  # base observation: "thesis" (eq. 4.2, 19 values) or "compact" (body frame, 15)
    terrain: str = "per_episode"  # spike fields: "per_episode" (drawn at every reset) or "fixed" (one per env, kept)
    terrain_seed: int = 0  # terrain="fixed": env i's field is drawn from (terrain_seed, i); another seed = unseen fields
    obs_spikes: int = 8  # obs="privileged": nearest spikes listed
    lidar_azimuths: int = 36  # every 360/36 = 10°, counter-clockwise from the heading
    lidar_elevations: tuple[float, ...] = (-10.0, 0.0, 10.0, 20.0)  # degrees, positive up
    lidar_range: float = 4.0  # m; value = range − distance
    lidar_cull: str = "exact"  # "exact": every spike is cast; "nearest": the lidar_cull_k nearest only (approximate)
    lidar_cull_k: int = 12  # lidar_cull="nearest": spikes cast (≥ num_spikes: all)
    lidar_ceiling: bool = False  # the ceiling z = z_max is a LiDAR plane (off: the LiDAR sees terrain only)
    lidar_target: bool = False  # the target is a LiDAR sphere of radius success_radius (off: terrain only)
    camera_width: int = 80  # pixels
    camera_height: int = 80  # pixels (square pixels: the vertical FOV follows from the aspect ratio)
    camera_hfov: float = 90.0  # degrees, horizontal field of view
    camera_cull_k: int = 20  # cast against the k nearest spikes only (≥ num_spikes: all; no range limit culls)
    camera_stabilised: bool = True  # gimbal: level, yaw only (fast path); False: rigid, full attitude
    camera_fog_distance: float = 6.0  # m, pixel = sky + exp(−t / this) · (surface − sky)
    camera_light: tuple[float, float, float] = (-0.5, 0.3, 0.8)  # world direction towards the light (normalised)
    camera_ambient: float = 0.35  # Lambert: albedo · (ambient + (1 − ambient) · max(0, n·l))
    camera_spike_rgb: tuple[float, float, float] = (0.62, 0.55, 0.5)  # spike albedo
    camera_target_rgb: tuple[float, float, float] = (0.95, 0.2, 0.1)  # target sphere albedo
    camera_ground_rgb: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (0.45, 0.58, 0.38), (0.33, 0.45, 0.28))  # checker albedos: cell ⌊x/s⌋ + ⌊y/s⌋ even, odd
    camera_checker: float = 0.5  # m, ground checker cell
    camera_sky_rgb: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (0.8, 0.86, 0.92), (0.38, 0.56, 0.85))  # horizon (and fog below it), zenith
    randomize_episode_start: bool = True  # first reset: random step counters in [0, max length)
    compile: bool = False  # torch.compile the per-step computation (first step compiles, ~30-60 s)

    def __post_init__(self) -> None:
        for name, choices in (("observation", OBSERVATIONS), ("terrain", TERRAINS), ("lidar_cull", LIDAR_CULLS)):
            if getattr(self, name) not in choices:
                raise ValueError(f"NavConfig.{name} must be one of {choices}, not {getattr(self, name)!r}")
        if self.terrain_seed < 0:
            raise ValueError(f"NavConfig.terrain_seed must be >= 0, not {self.terrain_seed}")
        from reciperl.envs.options import check_ranges

        check_ranges(self, {
            "episode_length_s": "> 0", "num_spikes": ">= 0", "spike_clearance": ">= 0", "spike_tries": ">= 1",
            "drone_radius": "> 0", "success_radius": ">= 0", "distance_scale": "> 0", "near_distance_scale": "> 0",
            "obs_spikes": ">= 0", "progress_reward_scale": ">= 0", "crash_penalty_ramp_start": ">= 0",
            "crash_penalty_ramp_steps": ">= 0", "lidar_azimuths": ">= 1", "lidar_range": "> 0", "lidar_cull_k": ">= 1",
            "camera_width": ">= 1", "camera_height": ">= 1", "camera_hfov": "in (0, 180)", "camera_cull_k": ">= 1",
            "camera_fog_distance": "> 0", "camera_ambient": "in [0, 1]", "camera_checker": "> 0",
        }, intervals=("arena_x", "arena_y", "spike_x", "spike_y", "start_goal_y", "start_goal_z"),
            nonneg_intervals=("spike_radius",))
        if not self.z_min < self.z_max:
            raise ValueError(f"NavConfig.z_min ({self.z_min}) must be below z_max ({self.z_max}): set env.z_min / env.z_max accordingly")


OBS_IDS = {"privileged": "reciperl/NavSpikes-v0", "lidar": "reciperl/NavSpikesLidar-v0",
           "camera": "reciperl/NavSpikesCamera-v0", "privileged_lidar": "reciperl/NavSpikesDistill-v0"}  # obs mode → env id
TERMS = ("lin_vel", "ang_vel", "distance_to_goal", "distance_near", "crash", "success", "progress")
#: the base observation's blocks (name, size) in order, per ``NavConfig.observation``
BASE_LAYOUTS: dict[str, tuple[tuple[str, int], ...]] = {
    "thesis": (("position", 3), ("quaternion", 4), ("target", 3), ("lin_vel_w", 3), ("ang_vel_w", 3),
               ("projected_gravity", 3)),
    "compact": (("lin_vel_b", 3), ("ang_vel_b", 3), ("projected_gravity", 3), ("goal_b", 3), ("position", 3)),
    # eq. 4.2 plus the goal in the body frame R(q)ᵀ(goal − p): a documented departure from the thesis
    # (with eq. 4.2 alone the policy never left the start in 1e7 steps; BENCHMARKS.md, spike navigation)
    "thesis_goal": (("position", 3), ("quaternion", 4), ("target", 3), ("lin_vel_w", 3), ("ang_vel_w", 3),
                    ("projected_gravity", 3), ("goal_b", 3)),
}
BASE_DIMS = {k: sum(d for _, d in v) for k, v in BASE_LAYOUTS.items()}  # thesis 19, compact 15
BASE = BASE_DIMS["thesis"]  # the default base's size (``BatchedNav.base_dim`` is the env's own)


class BatchedNav:
    """N quadrotors crossing spike fields to their goals, behind the torch VecEnv protocol."""

    def __init__(
        self,
        num_envs: int,
        obs: str = "privileged",
        device: str | torch.device = "cpu",
        params: QuadrotorParams = QuadrotorParams(),
        config: NavConfig = NavConfig(),
        dtype: torch.dtype = torch.float32,
    ) -> None:
        if obs == "state":
            raise ValueError("obs='state' was renamed to obs='privileged' (the base plus the nearest spikes); "
                             "'state' now means the global simulator state only")
        if obs not in OBS_IDS:
            raise ValueError(f"obs must be one of {tuple(OBS_IDS)}, not {obs!r}")
        self.num_envs, self.obs_mode = num_envs, obs
        self.device = torch.device(device)
        self.params, self.cfg, self.dtype = params, config, dtype
        self.dyn = QuadrotorDynamics(params, self.device, dtype)
        self.step_dt = params.policy_dt
        self.max_episode_length = int(np.ceil(config.episode_length_s / self.step_dt))
        self.env_id = OBS_IDS[obs]
        self.evaluation = False
        self.reset_every_step = self.device.type == "cuda"  # see the class docstring
        c = config
        self.lidar_shape = (1, c.lidar_azimuths, len(c.lidar_elevations))
        n_lidar = c.lidar_azimuths * len(c.lidar_elevations)
        self.obs_layout: dict[str, slice] = {}
        b = 0
        for name, size in BASE_LAYOUTS[c.observation]:
            self.obs_layout[name] = slice(b, b + size)
            b += size
        self.base_dim = b
        self.obs_layout["base"] = slice(0, b)
        self.camera_shape = (3, c.camera_height, c.camera_width)
        self.obs_shapes: dict[str, tuple[int, ...]] = {}  # structure of the image-like blocks of obs_layout
        # axes of an obs_shapes entry that wrap around: the LiDAR's azimuths cover the full 360°
        self.obs_periodic: dict[str, tuple[int, ...]] = {}
        if obs == "privileged":
            self.obs_layout["spikes"] = slice(b, b + 3 * min(c.obs_spikes, c.num_spikes))
        elif obs == "privileged_lidar":  # teacher-student distillation: both sensors, named groups
            k3 = 3 * min(c.obs_spikes, c.num_spikes)
            self.obs_layout["spikes"] = slice(b, b + k3)
            self.obs_layout["privileged"] = slice(0, b + k3)  # exactly obs="privileged"'s observation
            self.obs_layout["lidar"] = slice(b + k3, b + k3 + n_lidar)
            self.obs_shapes["lidar"] = self.lidar_shape
            self.obs_periodic["lidar"] = (1,)
        elif obs == "lidar":
            self.obs_layout["lidar"] = slice(b, b + n_lidar)
            self.obs_shapes["lidar"] = self.lidar_shape
            self.obs_periodic["lidar"] = (1,)
        else:
            self.obs_layout["camera"] = slice(b, b + math.prod(self.camera_shape))
            self.obs_shapes["camera"] = self.camera_shape
        block = {"privileged": "spikes", "lidar": "lidar", "camera": "camera", "privileged_lidar": "lidar"}[obs]
        dim = self.obs_layout[block].stop
        low, high = np.full(dim, -np.inf, np.float32), np.full(dim, np.inf, np.float32)
        if obs == "camera":
            low[b:], high[b:] = 0.0, 1.0
        self.single_observation_space = gym.spaces.Box(low, high, (dim,), np.float32)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
        az = [360.0 * i / c.lidar_azimuths for i in range(c.lidar_azimuths)]
        self._cos_el = torch.tensor([math.cos(math.radians(e)) for e in c.lidar_elevations], device=self.device, dtype=dtype)
        self.ray_dirs = lidar_directions(az, c.lidar_elevations, self.device, dtype).reshape(-1, 3)  # [A·E, 3]
        self._ray_flat = lidar_directions(az, (0.0,), self.device, dtype)[:, 0, :2]  # [A, 2] horizontal unit rays
        self._el_dirs = self.ray_dirs.view(c.lidar_azimuths, -1, 3)[:1]  # [1, E, 3]: the elevations' rays (any azimuth)
        self.camera = PinholeCamera(
            c.camera_width, c.camera_height, c.camera_hfov, fog_distance=c.camera_fog_distance, light=c.camera_light,
            ambient=c.camera_ambient, spike_rgb=c.camera_spike_rgb, target_rgb=c.camera_target_rgb,
            ground_rgb=c.camera_ground_rgb, checker=c.camera_checker, sky_rgb=c.camera_sky_rgb,
            device=self.device, dtype=dtype)  # built in every mode (tables only): ``camera_rgb`` works for all
        self._nonfinite_terms = torch.tensor([0.0, 0.0, 0.0, 0.0, c.crash_penalty, 0.0], device=self.device, dtype=dtype)
        # constants of the resets (``_fresh``), built once
        (ylo, yhi), (zlo, zhi) = c.start_goal_y, c.start_goal_z

        def const(x: Any) -> Tensor:
            return torch.tensor(x, device=self.device, dtype=dtype)

        self._start_goal_map = (const([c.start_x, ylo, zlo, c.goal_x, ylo, zlo]),
                                const([0.0, yhi - ylo, zhi - zlo, 0.0, yhi - ylo, zhi - zlo]),
                                torch.tensor([0, 0, 1, 2, 2, 3], device=self.device))
        (xlo, xhi), (sylo, syhi), (rlo, rhi) = c.spike_x, c.spike_y, c.spike_radius
        self._spike_map = (const([xlo, sylo, rlo]), const([xhi - xlo, syhi - sylo, rhi - rlo]))
        self._far = const([1e3, 1e3])
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(0)
        self.state = self.dyn.reset_state(num_envs)
        self.goal = torch.zeros(num_envs, 3, device=self.device, dtype=dtype)
        self.spike_xy = torch.zeros(num_envs, c.num_spikes, 2, device=self.device, dtype=dtype)
        self.spike_r = torch.zeros(num_envs, c.num_spikes, device=self.device, dtype=dtype)
        if c.terrain == "fixed":  # each env's one spike field, drawn now and kept by every reset
            self.terrain_xy, self.terrain_r = self._fixed_terrain(num_envs)
            self.spike_xy, self.spike_r = self.terrain_xy.clone(), self.terrain_r.clone()
        self.steps = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        #: env steps stepped so far (each ``step`` adds ``num_envs``): the crash-penalty curriculum's clock, in ``state_dict``
        self.env_steps = 0
        self.ep_len = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self.ep_ret = torch.zeros(num_envs, dtype=torch.float64, device=self.device)
        self.term_sums = torch.zeros(num_envs, len(TERMS), dtype=torch.float64, device=self.device)
        self.reached = torch.zeros(num_envs, dtype=torch.bool, device=self.device)  # goal reached this episode
        # the pure per-step computation, compiled per instance when asked (the eager one otherwise)
        self._core = torch.compile(self._step_core, dynamic=False) if config.compile else self._step_core

    # ------------------------------------------------------------------ resets
    def _u(self, *shape: int) -> Tensor:
        return torch.rand(*shape, generator=self.generator, device=self.device, dtype=self.dtype)

    def _first_valid(self, cand: Tensor, r: Tensor, ok: Tensor) -> tuple[Tensor, Tensor]:
        """The first valid of each spike's candidates, centres ``cand [n, m, tries, 2]`` and radii ``r [n, m, tries]``,
        by ``ok [n, m, tries]``: centres ``[n, m, 2]`` and radii ``[n, m]``; a spike with no valid candidate is
        parked far outside."""
        first = torch.argmax(ok.to(torch.int8), dim=-1)  # first True (0 if none)
        xy = cand.gather(2, first[..., None, None].expand(-1, -1, 1, 2)).squeeze(2)
        rr = r.gather(2, first[..., None]).squeeze(2)
        xy = torch.where(ok.any(-1)[..., None], xy, self._far.to(xy.device))  # out of every ray's reach
        return xy, rr

    def _fixed_terrain(self, n: int) -> tuple[Tensor, Tensor]:
        """``terrain="fixed"``: the spike fields of envs ``0..n−1``, centres ``[n, M, 2]`` and radii ``[n, M]``.

        Env ``i``'s field depends only on ``(terrain_seed, i)``: its candidates come from a CPU generator
        seeded by ``numpy.random.SeedSequence([terrain_seed, i])`` (so every device, and every env count,
        gets the same field for env ``i``). The fields must suit every episode's start and goal, so each
        spike's surface keeps ``spike_clearance`` from the whole start segment ``(start_x, start_goal_y)``
        and goal segment ``(goal_x, start_goal_y)`` (horizontal distance to the segment), rejection-sampled
        like the per-episode fields: every start and goal drawn later respects the clearance rule.
        """
        c = self.cfg
        m, tries = c.num_spikes, c.spike_tries
        g = torch.Generator()
        u = torch.empty(n, m, tries, 3, dtype=self.dtype)
        for i in range(n):
            g.manual_seed(int(np.random.SeedSequence([c.terrain_seed, i]).generate_state(1, np.uint64)[0]))
            torch.rand(m, tries, 3, generator=g, dtype=self.dtype, out=u[i])
        lo, span = (t.cpu() for t in self._spike_map)
        x = lo + span * u  # (x, y, radius) candidates [n, m, tries, 3]
        ylo, yhi = c.start_goal_y

        def gap(x0: float) -> Tensor:  # surface distance to the segment {x0} × [ylo, yhi]
            dy = x[..., 1] - x[..., 1].clamp(ylo, yhi)
            return ((x[..., 0] - x0).square() + dy.square()).sqrt() - x[..., 2]

        ok = (gap(c.start_x) >= c.spike_clearance) & (gap(c.goal_x) >= c.spike_clearance)
        xy, rr = self._first_valid(x[..., :2].contiguous(), x[..., 2], ok)
        return xy.to(self.device), rr.to(self.device)

    def _fresh(self, idx: Tensor | None = None) -> tuple[QuadrotorState, Tensor, Tensor, Tensor]:
        """New episodes for all envs (or the envs ``idx``): drone state, goal, spike centres and radii (no
        Python loop; fixed-try rejection). ``terrain="fixed"``: the envs' own fields (copies)."""
        c = self.cfg
        n = self.num_envs if idx is None else int(idx.numel())
        u = self._u(n, 5)
        # start (start_x, y ~ U, z ~ U) and goal (goal_x, y ~ U, z ~ U) by one affine map lo + span·u of
        # u's columns (span 0 on x: exactly start_x / goal_x); the same float ops as one map per column
        lo, span, cols = self._start_goal_map
        sg = (lo + span * u[:, cols]).view(n, 2, 3)
        start, goal = sg[:, 0], sg[:, 1]
        yaw = (2 * u[:, 4] - 1) * math.pi if c.random_yaw else torch.zeros_like(u[:, 4])
        state = self.dyn.reset_state(n, pos=start, quat=quat_from_yaw(yaw), device=self.device, dtype=self.dtype)
        if c.terrain == "fixed":
            if idx is None:
                return state, goal, self.terrain_xy.clone(), self.terrain_r.clone()
            return state, goal, self.terrain_xy[idx], self.terrain_r[idx]
        # rejection sampling with a fixed number of candidates: first valid candidate per spike
        m, tries = c.num_spikes, c.spike_tries
        lo, span = self._spike_map
        x = lo + span * self._u(n, m, tries, 3)  # (x, y, radius) candidates [n, m, tries, 3]
        cand, r = x[..., :2].contiguous(), x[..., 2]  # [n, m, tries, 2], [n, m, tries]
        ds = torch.linalg.vector_norm(cand - start[:, None, None, :2], dim=-1) - r
        dg = torch.linalg.vector_norm(cand - goal[:, None, None, :2], dim=-1) - r
        xy, rr = self._first_valid(cand, r, (ds >= c.spike_clearance) & (dg >= c.spike_clearance))
        return state, goal, xy, rr

    def reset(self, seed: int | None = None) -> Tensor:
        if seed is not None:
            self.generator.manual_seed(seed)
        self.state, self.goal, self.spike_xy, self.spike_r = self._fresh()
        if self.cfg.randomize_episode_start and not self.evaluation:
            self.steps = torch.randint(0, self.max_episode_length, (self.num_envs,), generator=self.generator, device=self.device)
        else:
            self.steps.zero_()
        self.ep_len.zero_()
        self.ep_ret.zero_()
        self.term_sums.zero_()
        self.reached.zero_()
        return self._obs()

    # ------------------------------------------------------------------ sensing
    def _subset(self, idx: Tensor | None) -> tuple[QuadrotorState, Tensor, Tensor, Tensor]:
        """State, goal and spike field of all envs, or of the envs ``idx`` only (after a partial reset)."""
        if idx is None:
            return self.state, self.goal, self.spike_xy, self.spike_r
        return self.state[idx], self.goal[idx], self.spike_xy[idx], self.spike_r[idx]

    def lidar_distances(self, idx: Tensor | None = None) -> Tensor:
        """Distance to the first hit of every ray, ``[N, A·E]`` (azimuth-major), clipped to the range."""
        s, goal, spike_xy, spike_r = self._subset(idx)
        spike_xy, spike_r = self._lidar_spikes(s.pos[:, :2], spike_xy, spike_r)
        return self._cast_lidar(s, goal, spike_xy, spike_r, heading_cos_sin(rotation_matrix_t(s.quat.t())))

    def _lidar_spikes(self, pos_xy: Tensor, spike_xy: Tensor, spike_r: Tensor,
                      surface: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """The spikes the LiDAR casts: all (``lidar_cull="exact"``) or the ``lidar_cull_k`` nearest (``"nearest"``)."""
        c = self.cfg
        if c.lidar_cull == "nearest" and c.lidar_cull_k < c.num_spikes:
            return nearest_k_spikes(pos_xy, spike_xy, spike_r, c.lidar_cull_k, surface)
        return spike_xy, spike_r

    def _cast_lidar(self, s: QuadrotorState, goal: Tensor, cxy: Tensor, cr: Tensor, heading: tuple[Tensor, Tensor]) -> Tensor:
        """``lidar_distances`` of the state ``s`` against the (already culled) spikes ``cxy``, ``cr``; ``heading``:
        ``cos``, ``sin`` of the drones' headings (``heading_cos_sin``)."""
        c = self.cfg
        n = s.num_envs
        origin = s.pos[:, None, :]
        # spikes are vertical: the hit distance depends on the azimuth only, t = t_horizontal / cos(el),
        # so cast the A horizontal unit rays (cos, sin)(az + ψ) and scale them (E times less work than all A·E)
        t_h = ray_vertical_cylinders_envs(s.pos[:, :2], heading_rotate(self._ray_flat, *heading), cxy, cr)  # [N, A]
        t = t_h[:, :, None] / self._cos_el  # [N, A, E]
        # the planes: heading turns no ray's z, so the hit distance depends on the elevation only ([N, E])
        for h in (0.0, c.z_max) if c.lidar_ceiling else (0.0,):
            t = torch.minimum(t, ray_horizontal_plane(origin, self._el_dirs, h)[:, None, :])
        t = t.reshape(n, -1)
        if c.lidar_target:
            dirs = heading_rotate(self.ray_dirs, *heading)  # [N, A·E, 3]
            sph_r = torch.full((n, 1), c.success_radius, device=self.device, dtype=self.dtype)
            t = torch.minimum(t, ray_spheres(origin, dirs, goal[:, None, :], sph_r))
        return t.clamp(max=c.lidar_range)

    def lidar(self, idx: Tensor | None = None) -> Tensor:
        """The LiDAR observation block ``range − distance``, flat ``[N, A·E]`` (azimuth-major)."""
        return self.cfg.lidar_range - self.lidar_distances(idx)

    def lidar_view(self, obs: Tensor) -> Tensor:
        """Structured LiDAR ``[N, 1, A, E]`` (channel, azimuth, elevation) from flat ``obs="lidar"`` observations."""
        return obs[..., self.obs_layout["lidar"]].reshape(*obs.shape[:-1], *self.lidar_shape)

    def camera_image(self, idx: Tensor | None = None, out: Tensor | None = None) -> Tensor:
        """Camera images of all envs (or of ``idx``), float in [0, 1], ``[N, 3, H, W]`` (into ``out`` if given).

        Available in every obs mode (e.g. to watch a LiDAR policy fly); only ``obs="camera"`` observes it."""
        c = self.cfg
        s, goal, spike_xy, spike_r = self._subset(idx)
        if c.camera_cull_k < c.num_spikes:
            spike_xy, spike_r = nearest_k_spikes(s.pos[:, :2], spike_xy, spike_r, c.camera_cull_k)
        return self.camera.render(s.pos, s.quat, spike_xy, spike_r, goal, c.success_radius, c.camera_stabilised, out)

    def camera_view(self, obs: Tensor) -> Tensor:
        """Structured images ``[N, 3, H, W]`` (float in [0, 1]) from flat ``obs="camera"`` observations."""
        return obs[..., self.obs_layout["camera"]].reshape(*obs.shape[:-1], *self.camera_shape)

    def camera_rgb(self, index: int = 0) -> np.ndarray:
        """The current camera image of env ``index`` as uint8 ``[H, W, 3]`` (``round(255·x)``), for display."""
        img = self.camera_image(torch.tensor([index], device=self.device))[0]
        return to_uint8(img).permute(1, 2, 0).cpu().numpy()

    def _base(self, s: QuadrotorState, goal: Tensor) -> tuple[Tensor, Tensor]:
        """The base observation ``[N, base_dim]`` (``NavConfig.observation``) and ``R(q)`` component-major ``[3, 3, N]``.

        ``"thesis"`` (eq. 4.2): ``p``, ``q``, the target, ``v`` (world), ``R(q) ω_b`` (world), ``R(q)ᵀ(0, 0, −1)``;
        ``"compact"``: ``body_observation(append_pos=True)``; ``"thesis_goal"``: the thesis's plus ``R(q)ᵀ(goal − p)``.
        """
        if self.cfg.observation == "compact":
            return body_observation(s, goal, append_pos=True, return_rot=True)
        rot = rotation_matrix_t(s.quat.t())
        w = s.ang_vel.t()  # body frame [3, N]
        ang_w = w[0] * rot[:, 0] + w[1] * rot[:, 1] + w[2] * rot[:, 2]  # R ω: the columns of R weighted by ω_b
        rows = (s.pos.t(), s.quat.t(), goal.t(), s.lin_vel.t(), ang_w, -rot[2])  # g_b = R(q)ᵀ(0, 0, −1) = −R[2, :]
        if self.cfg.observation == "thesis_goal":
            d = (goal - s.pos).t()  # [3, N]
            rows = rows + (d[0] * rot[0] + d[1] * rot[1] + d[2] * rot[2],)  # R(q)ᵀ d: rows of R weighted by d
        return torch.cat(rows).t().contiguous(), rot

    def _observe(self, s: QuadrotorState, goal: Tensor, spike_xy: Tensor, spike_r: Tensor,
                 surface: Tensor | None = None) -> Tensor:
        """The observation of the envs in ``s`` (pure: tensors in, tensors out); ``obs="camera"``: the base
        only (``_with_camera`` renders the image into the full observation). ``surface``: the drones' spike
        surface distances ``[N, M]`` if the caller has them (the step's collision check)."""
        base, rot = self._base(s, goal)
        if self.obs_mode == "camera":
            return base
        heading = heading_cos_sin(rot)  # cos, sin of the heading ψ = yaw_from_quat(q)
        p = s.pos
        if self.obs_mode == "lidar":
            spike_xy, spike_r = self._lidar_spikes(p[:, :2], spike_xy, spike_r, surface)
            return torch.cat((base, self.cfg.lidar_range - self._cast_lidar(s, goal, spike_xy, spike_r, heading)), -1)
        if self.obs_mode == "privileged_lidar":
            priv = self._nearest_spikes(s, base, spike_xy, spike_r, surface, heading)
            sxy, sr = self._lidar_spikes(p[:, :2], spike_xy, spike_r, surface)
            return torch.cat((priv, self.cfg.lidar_range - self._cast_lidar(s, goal, sxy, sr, heading)), -1)
        return self._nearest_spikes(s, base, spike_xy, spike_r, surface, heading)

    def _nearest_spikes(self, s: QuadrotorState, base: Tensor, spike_xy: Tensor, spike_r: Tensor,
                        surface: Tensor | None, heading: tuple[Tensor, Tensor]) -> Tensor:
        """base + the ``obs_spikes`` nearest spikes in the body-yaw frame (the privileged observation)."""
        p = s.pos
        if surface is None:
            surface = spike_surface_distances(p[:, :2], spike_xy, spike_r)
        idx = nearest_k_indices(surface, (self.obs_layout["spikes"].stop - self.obs_layout["spikes"].start) // 3)
        # the k nearest spikes relative to the drone, in the body-yaw frame, component-wise ([N, k] each)
        dx = spike_xy[..., 0].gather(1, idx) - p[:, 0:1]
        dy = spike_xy[..., 1].gather(1, idx) - p[:, 1:2]
        cy, sy = heading[0][:, None], heading[1][:, None]
        bx = cy * dx + sy * dy
        by = -sy * dx + cy * dy
        spikes = torch.stack((bx, by, spike_r.gather(1, idx)), -1).reshape(s.num_envs, -1)
        return torch.cat((base, spikes), -1)

    def _with_camera(self, base: Tensor, idx: Tensor | None = None) -> Tensor:
        """``obs="camera"``: the full observation, the image rendered straight into it (no [N, 3·H·W] concatenation copy)."""
        n = base.shape[0]
        obs = torch.empty(n, self.single_observation_space.shape[0], device=self.device, dtype=self.dtype)
        obs[:, :self.base_dim] = base
        self.camera_image(idx, out=obs[:, self.base_dim:].view(n, *self.camera_shape))
        return obs

    def _obs(self, idx: Tensor | None = None) -> Tensor:
        obs = self._observe(*self._subset(idx))
        return self._with_camera(obs, idx) if self.obs_mode == "camera" else obs

    # ------------------------------------------------------------------ step
    def _step_core(self, pos: Tensor, lin_vel: Tensor, quat: Tensor, ang_vel: Tensor, wrench: Tensor, goal: Tensor,
                   spike_xy: Tensor, spike_r: Tensor, reached: Tensor, actions: Tensor) -> tuple[Tensor, ...]:
        """The pure part of ``step`` (tensors in, tensors out; no host sync): the state fields after the step,
        then ``obs`` (the base only for ``obs="camera"``), ``terms [N, 6]``, ``reward``, ``dist`` (to the goal),
        ``crash``, ``arrived`` (first arrival this episode) and ``terminated``."""
        c = self.cfg
        s = self.dyn.step(QuadrotorState(pos, lin_vel, quat, ang_vel, wrench), actions.clamp(-1.0, 1.0))
        p = s.pos
        finite = s.finite()
        dist = torch.linalg.vector_norm(goal - p, dim=-1)
        # drone–spike surface distances once per step: the collision check and the observation's nearest spikes
        surface = spike_surface_distances(p[:, :2], spike_xy, spike_r)
        hit_spike = (surface < c.drone_radius).any(-1)
        z = p[:, 2]
        out_z = (z < c.z_min) | (z > c.z_max)
        out_xy = (p[:, 0] < c.arena_x[0]) | (p[:, 0] > c.arena_x[1]) | (p[:, 1] < c.arena_y[0]) | (p[:, 1] > c.arena_y[1])
        crash = out_z | out_xy | hit_spike | ~finite
        arrived = (dist < c.success_radius) & ~crash & ~reached  # first arrival this episode
        terminated = crash | arrived if c.terminate_on_success else crash
        obs = self._observe(s, goal, spike_xy, spike_r, surface)
        terms = torch.stack((
            # ‖v_b‖² = ‖v‖² (a rotation keeps the norm): the compact base has v_b at hand, the thesis base v
            *goal_reward_terms(s, dist, c, self.step_dt, obs[:, 0:3] if c.observation == "compact" else s.lin_vel),
            (1 - torch.tanh(dist / c.near_distance_scale)) * (c.near_distance_reward_scale * self.step_dt),
            crash.to(self.dtype) * c.crash_penalty,
            arrived.to(self.dtype) * c.success_bonus,
        ), -1)
        terms = torch.where(finite[:, None], terms, self._nonfinite_terms)  # a NaN state: only the crash penalty
        reward = terms.sum(-1)
        # the progress term apart, so that with it off the reward is the six-term sum to the bit
        if c.progress_reward_scale:
            progress = (torch.linalg.vector_norm(goal - pos, dim=-1) - dist) * c.progress_reward_scale
            progress = torch.where(finite, progress, 0.0)
            reward = reward + progress
        else:
            progress = torch.zeros_like(reward)
        terms = torch.cat((terms, progress[:, None]), -1)
        return s.pos, s.lin_vel, s.quat, s.ang_vel, s.wrench, obs, terms, reward, dist, crash, arrived, terminated

    def step(self, actions: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, dict[str, Any]]:
        s = self.state
        *x, obs, terms, reward, dist, crash, arrived, terminated = self._core(
            s.pos, s.lin_vel, s.quat, s.ang_vel, s.wrench, self.goal, self.spike_xy, self.spike_r, self.reached,
            actions.to(self.device, self.dtype))
        self.state = QuadrotorState(*x)
        self.reached |= arrived
        if self.cfg.crash_penalty_ramp_steps:  # the crash-penalty curriculum, apart from the core (its factor a host float)
            extra = self.crash_penalty_at() - self.cfg.crash_penalty
            if extra:
                adjust = crash.to(self.dtype) * extra
                reward = reward + adjust
                terms[:, TERMS.index("crash")] += adjust
        self.env_steps += self.num_envs
        if self.obs_mode == "camera":
            obs = self._with_camera(obs)
        self.steps += 1
        self.ep_len += 1
        truncated = (self.steps >= self.max_episode_length - 1) & ~terminated
        self.ep_ret += reward.to(torch.float64)
        self.term_sums += terms.to(torch.float64)
        info: dict[str, Any] = {}
        done = terminated | truncated
        if self.reset_every_step or bool(done.any()):
            sums = self.term_sums.t().contiguous()  # one copy; its rows are the per-term episode sums
            info = {
                "final_obs": obs,
                "done": done,
                "episode_return": self.ep_ret.clone(),
                "episode_length": self.ep_len.clone(),
                "episode_metrics": {
                    **{f"reward_terms/{k}": sums[i] for i, k in enumerate(TERMS)},
                    "episode/success": self.reached.to(torch.float32),
                    "episode/crash": crash.to(torch.float32),
                    "episode/final_distance_to_goal": torch.nan_to_num(dist, nan=0.0, posinf=0.0),
                },
            }
            if self.reset_every_step:
                return self._reset_where(done, obs), reward, terminated, truncated, info
            # fresh episodes drawn for the done envs only (the spike field's rejection sampling is the
            # costly part of a reset; ``done.any()`` above has synchronised already)
            idx = done.nonzero().squeeze(-1)
            fresh, goal, sxy, sr = self._fresh(idx)
            s = self.state
            self.state = QuadrotorState(*(getattr(s, f.name).index_copy(0, idx, getattr(fresh, f.name)) for f in fields(s)))
            self.goal = self.goal.index_copy(0, idx, goal)
            self.spike_xy = self.spike_xy.index_copy(0, idx, sxy)
            self.spike_r = self.spike_r.index_copy(0, idx, sr)
            self.steps = torch.where(done, 0, self.steps)
            self.ep_len = torch.where(done, 0, self.ep_len)
            self.ep_ret = torch.where(done, 0.0, self.ep_ret)
            self.term_sums = torch.where(done[:, None], 0.0, self.term_sums)
            self.reached = self.reached & ~done
            # only the reset envs need a new observation (the LiDAR cast is the costly part of one); their
            # state, goal and spikes are the fresh draws (the camera renders from the env's own tensors)
            new = self._with_camera(self._observe(fresh, goal, sxy, sr), idx) if self.obs_mode == "camera" \
                else self._observe(fresh, goal, sxy, sr)
            obs = obs.index_copy(0, idx, new)
        return obs, reward, terminated, truncated, info

    def _reset_where(self, done: Tensor, obs: Tensor) -> Tensor:
        """Fresh episodes drawn and observed for every env, kept where ``done`` (``reset_every_step``: no host sync)."""
        fresh, goal, sxy, sr = self._fresh()
        s, keep = self.state, done[:, None]
        self.state = QuadrotorState(*(torch.where(keep, getattr(fresh, f.name), getattr(s, f.name)) for f in fields(s)))
        self.goal = torch.where(keep, goal, self.goal)
        self.spike_xy = torch.where(done[:, None, None], sxy, self.spike_xy)
        self.spike_r = torch.where(keep, sr, self.spike_r)
        self.steps = torch.where(done, 0, self.steps)
        self.ep_len = torch.where(done, 0, self.ep_len)
        self.ep_ret = torch.where(done, 0.0, self.ep_ret)
        self.term_sums = torch.where(keep, 0.0, self.term_sums)
        self.reached = self.reached & ~done
        new = self._observe(fresh, goal, sxy, sr)
        if self.obs_mode == "camera":  # the camera renders from the env's tensors: the fresh ones where done
            new = self._with_camera(new)
        return torch.where(keep, new, obs)

    def crash_penalty_at(self, env_steps: int | None = None) -> float:
        """The crash penalty after ``env_steps`` (default: this env's count): ``crash_penalty`` until
        ``crash_penalty_ramp_start``, then linear to ``crash_penalty_final`` over ``crash_penalty_ramp_steps``."""
        c = self.cfg
        if c.crash_penalty_ramp_steps <= 0:
            return c.crash_penalty
        t = self.env_steps if env_steps is None else env_steps
        f = min(max(t - c.crash_penalty_ramp_start, 0) / c.crash_penalty_ramp_steps, 1.0)
        return c.crash_penalty + (c.crash_penalty_final - c.crash_penalty) * f

    # ------------------------------------------------------------------ protocol rest
    def state_dict(self) -> dict[str, Any]:
        # clones: on CPU ``.cpu()`` is the same tensor, and ``steps``/``ep_len`` are updated in place
        t = {"state": self.state.as_tensor(), "goal": self.goal, "spike_xy": self.spike_xy, "spike_r": self.spike_r,
             "steps": self.steps, "ep_len": self.ep_len, "ep_ret": self.ep_ret, "term_sums": self.term_sums,
             "reached": self.reached}
        if self.cfg.terrain == "fixed":  # the envs' own fields, so that a resume keeps them exactly
            t.update(terrain_xy=self.terrain_xy, terrain_r=self.terrain_r)
        return {"supported": True, **{k: v.detach().cpu().clone() for k, v in t.items()},
                "generator": self.generator.get_state(), "env_steps": self.env_steps}

    def load_state_dict(self, sd: dict[str, Any]) -> bool:
        self.state = QuadrotorState.from_tensor(sd["state"].to(self.device))
        sd = {"reached": torch.zeros_like(sd["steps"], dtype=torch.bool), **sd}  # saved before success was sticky
        if sd["term_sums"].shape[-1] < len(TERMS):  # saved before the progress term: its sums start at 0
            sd = {**sd, "term_sums": torch.nn.functional.pad(sd["term_sums"], (0, len(TERMS) - sd["term_sums"].shape[-1]))}
        for k in ("goal", "spike_xy", "spike_r", "steps", "ep_len", "ep_ret", "term_sums", "reached"):
            setattr(self, k, sd[k].to(self.device).clone())
        if self.cfg.terrain == "fixed" and "terrain_xy" in sd:
            self.terrain_xy, self.terrain_r = (sd[k].to(self.device).clone() for k in ("terrain_xy", "terrain_r"))
        self.generator.set_state(sd["generator"])
        self.env_steps = int(sd.get("env_steps", 0))  # saved before the crash-penalty curriculum: its clock starts at 0
        return True

    def render(self, index: int = 0) -> np.ndarray:
        """Top view with the LiDAR hits; with ``obs="camera"`` the spike hits of the camera's horizontal column
        rays instead and, to its right, the camera image (nearest-neighbour scaled up)."""
        pos = self.state.pos[index]
        yaw = yaw_from_quat(self.state.quat[index : index + 1])
        if self.obs_mode != "camera":
            d = self.lidar_distances()[index]
            dirs = yaw_rotate(self.ray_dirs, yaw)[0]
            hits = (pos + d[:, None] * dirs)[d < self.cfg.lidar_range]
        else:
            dirs = self.camera.column_rays(yaw)  # [1, W, 3]
            one = slice(index, index + 1)
            d = ray_vertical_cylinders(pos[None, None], dirs, self.spike_xy[one], self.spike_r[one])[0]
            hits = (pos + d[:, None] * dirs[0])[d < 3 * self.cfg.camera_fog_distance]  # beyond: fogged out
        top = render_nav(pos.tolist(), self.state.quat[index].tolist(), self.goal[index].tolist(),
                         self.spike_xy[index].tolist(), self.spike_r[index].tolist(), hits.tolist(), self.cfg)
        if self.obs_mode != "camera":
            return top
        cam = camera_strip(self.camera_rgb(index), top.shape[0])
        gap = np.full((top.shape[0], 8, 3), 245, np.uint8)
        return np.ascontiguousarray(np.concatenate((top, gap, cam), 1))

    def close(self) -> None:
        pass


def render_nav(pos: list[float], quat: list[float], goal: list[float], spike_xy: list[list[float]],
               spike_r: list[float], hits: list[list[float]], cfg: NavConfig = NavConfig(),
               scale: float = 48.0) -> np.ndarray:
    """Top view (x right, y up) of one env: arena, spikes (grey circles), goal (green ring, success
    radius), drone (blue dot and heading) and the LiDAR rays' hit points (orange), PIL-drawn."""
    from PIL import Image, ImageDraw

    (x0, x1), (y0, y1) = cfg.arena_x, cfg.arena_y
    pad = 10
    w, h = int((x1 - x0) * scale) + 2 * pad, int((y1 - y0) * scale) + 2 * pad
    img = Image.new("RGB", (w, h), (245, 245, 245))
    d = ImageDraw.Draw(img)

    def px(x: float, y: float) -> tuple[float, float]:
        return (pad + (x - x0) * scale, pad + (y1 - y) * scale)

    d.rectangle([px(x0, y1), px(x1, y0)], outline=(0, 0, 0))
    for (cx, cy), r in zip(spike_xy, spike_r):
        a, b = px(cx, cy)
        rr = max(r * scale, 1.5)
        d.ellipse([a - rr, b - rr, a + rr, b + rr], fill=(110, 110, 110))
    gx, gy = px(goal[0], goal[1])
    gr = cfg.success_radius * scale
    d.ellipse([gx - gr, gy - gr, gx + gr, gy + gr], outline=(40, 160, 40), width=3)
    dx, dy = px(pos[0], pos[1])
    for hx, hy, _ in hits:
        a, b = px(hx, hy)
        d.line([(dx, dy), (a, b)], fill=(250, 200, 150))
        d.ellipse([a - 2, b - 2, a + 2, b + 2], fill=(230, 120, 20))
    qw, qx, qy, qz = quat
    heading = (1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy + qw * qz))
    d.ellipse([dx - 5, dy - 5, dx + 5, dy + 5], fill=(30, 60, 200))
    d.line([(dx, dy), (dx + 14 * heading[0], dy - 14 * heading[1])], fill=(30, 60, 200), width=2)
    d.text((pad + 4, pad + 2), f"top (x, y)  z={pos[2]:.2f}", fill=(0, 0, 0))
    return np.asarray(img)
