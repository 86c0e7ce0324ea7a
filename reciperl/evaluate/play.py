"""Watch a policy: run the deterministic policy in one rendered env and write an animated GIF."""

from __future__ import annotations

import io
import math
import os
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch

from reciperl.envs.flat_obs import flat_observation
from reciperl.envs.gym_adapter import EnvError, check_action_space, make_gym_env
from reciperl.nn.actor_critic import ActorCritic

#: GIFs above this are subsampled in time (every k-th frame, each shown k times as long)
MAX_GIF_BYTES = 10 * 1024 * 1024


def _require_pil() -> Any:
    try:
        from PIL import Image
    except ImportError:
        raise ImportError("writing GIFs needs Pillow: pip install 'reciperl[export]'") from None
    return Image


def _make_render_env(env: str | Callable[[], gym.Env]) -> gym.Env:
    if isinstance(env, str):
        from reciperl.envs.registry import NATIVE

        if env in NATIVE and env not in gym.registry:  # native ids registered with Gymnasium render via their view
            raise EnvError(f"'{env}' is a native batched environment without an rgb_array renderer; "
                           "recording a GIF needs a Gymnasium environment")
        modes = _render_modes(env)
        if modes is not None and "rgb_array" not in modes:
            raise EnvError(f"environment '{env}' cannot render frames: its render modes are {modes}, "
                           "recording a GIF needs 'rgb_array'")
    e = make_gym_env(env, render_mode="rgb_array")
    if e.render_mode != "rgb_array":
        e.close()
        raise EnvError(f"environment {env!r} was made with render_mode={e.render_mode!r}; recording a GIF "
                       "needs an env created with render_mode='rgb_array'")
    return e


def _render_modes(env_id: str) -> list[str] | None:
    try:
        spec = gym.spec(env_id)
    except gym.error.Error:
        return None  # make_gym_env reports unknown ids with its own message
    try:
        meta = getattr(spec.entry_point, "metadata", None)
        if meta is None and isinstance(spec.entry_point, str):
            mod, _, attr = spec.entry_point.partition(":")
            import importlib

            meta = getattr(getattr(importlib.import_module(mod), attr), "metadata", None)
    except Exception:  # noqa: BLE001 - optional dependency missing: let make_gym_env explain
        return None
    return None if meta is None else list(meta.get("render_modes", []))


def _frame(env: gym.Env) -> np.ndarray:
    try:
        f = env.render()
    except Exception as e:  # noqa: BLE001 - e.g. pygame / a display missing
        raise EnvError(f"{env.spec.id if env.spec else env}: rendering an rgb_array frame failed "
                       f"({type(e).__name__}: {e}); classic-control envs need pygame: pip install 'reciperl[play]'") from None
    if isinstance(f, list):  # render_mode "rgb_array_list"-like wrappers
        f = f[-1] if f else None
    if not isinstance(f, np.ndarray) or f.ndim != 3 or f.shape[-1] not in (3, 4):
        raise EnvError(f"{env.spec.id if env.spec else env}: render() returned "
                       f"{type(f).__name__ if not isinstance(f, np.ndarray) else f.shape}, not an HxWx3 rgb array")
    return np.ascontiguousarray(f[..., :3], dtype=np.uint8)


def _min_stride(fps: float) -> int:
    """Smallest stride giving >= 20 ms a frame (browsers slow shorter GIF delays down to 100 ms)."""
    return max(1, math.ceil(fps * 0.020 - 1e-9))


def _durations(n: int, period_ms: float) -> list[int]:
    """Per-frame delays in the GIF's 10 ms units whose running sum tracks ``k * period_ms``."""
    edges = [int(round(k * period_ms / 10.0)) * 10 for k in range(n + 1)]
    return [b - a for a, b in zip(edges[:-1], edges[1:])]


def _encode_gif(frames: list[Any], fps: float, stride: int) -> bytes:
    sel = frames[::stride]
    durations = _durations(len(sel), 1000.0 * stride / fps)
    buf = io.BytesIO()
    sel[0].save(buf, format="GIF", save_all=True, append_images=sel[1:], duration=durations, loop=0,
                optimize=False, disposal=1)
    return buf.getvalue()


@torch.no_grad()
def record_gif(
    model: ActorCritic,
    env_id: str | Callable[[], gym.Env],
    path: str | Path,
    episodes: int = 1,
    max_frames: int = 1000,
    fps: float = 30,
    seed: int = 0,
) -> dict[str, Any]:
    """Run ``episodes`` deterministic episodes (at most ``max_frames`` frames) and write them as a GIF.

    ``env_id`` is a Gymnasium id (made with ``render_mode="rgb_array"``) or a factory returning an env
    already made that way. Returns ``{"frames", "returns", "lengths", "path", "stride", "bytes",
    "complete"}``: ``returns`` are the finished episodes' returns, ``frames`` the number of frames
    written (Pillow merges identical consecutive ones, so the file may hold fewer, with the same total
    duration), ``stride`` the temporal subsampling (every ``stride``-th frame, shown ``stride`` times as
    long) used to keep the file under ~10 MB and every frame delay >= 20 ms (fps above 50), and
    ``complete`` is False when ``max_frames`` cut the last episode short. Frame delays are dithered
    over GIF's 10 ms units so the playback speed matches ``fps`` on average.
    """
    if episodes < 1 or max_frames < 1 or fps <= 0:
        raise ValueError("episodes and max_frames must be >= 1 and fps > 0")
    Image = _require_pil()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # rgb_array frames need no display: SDL's dummy driver keeps pygame from probing for one (and from
    # printing "XDG_RUNTIME_DIR is invalid" on headless machines); a user's own choice is kept
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    env = _make_render_env(env_id)
    space = env.action_space
    try:
        name = env_id if isinstance(env_id, str) else "the environment"
        check_action_space(space, name)
        # the observation as training saw it: a Dict flattened in its key order, an image as its flat
        # channel-first vector (uint8 / 255), by the Gym adapter's one rule
        flat_obs = flat_observation(env.observation_space, name).one
    except EnvError:
        env.close()
        raise
    try:
        device = next(model.parameters()).device
    except StopIteration:
        device = torch.device("cpu")
    was_training = model.training
    model.eval()
    frames: list[Any] = []
    palette = None

    def grab() -> None:
        nonlocal palette
        img = Image.fromarray(_frame(env))
        # one global palette (from the first frame) keeps colours stable and the GIF small
        if palette is None:
            palette = img.quantize(colors=256)
            frames.append(palette)
        else:
            frames.append(img.quantize(palette=palette, dither=Image.Dither.NONE))

    returns: list[float] = []
    lengths: list[int] = []
    complete = True
    try:
        for ep in range(episodes):
            if len(frames) >= max_frames:
                complete = False
                break
            obs, _ = env.reset(seed=seed + ep)
            grab()
            ret, length, done = 0.0, 0, False
            while not done:
                if len(frames) >= max_frames:
                    complete = False
                    break
                x = torch.as_tensor(flat_obs(obs).reshape(1, -1), device=device)
                a = model.act_deterministic(x)[0].cpu().numpy()
                if isinstance(space, gym.spaces.Discrete):
                    act: Any = int(a)
                elif isinstance(space, (gym.spaces.MultiDiscrete, gym.spaces.MultiBinary)):
                    act = a.astype(space.dtype).reshape(space.shape)
                else:
                    act = np.clip(a.astype(space.dtype or np.float32).reshape(space.shape), space.low, space.high)
                obs, r, term, trunc, _ = env.step(act)
                ret += float(r)
                length += 1
                done = bool(term or trunc)
                grab()
            if not complete:
                break
            returns.append(ret)
            lengths.append(length)
    finally:
        env.close()
        model.train(was_training)

    stride = _min_stride(fps)
    data = _encode_gif(frames, fps, stride)
    while len(data) > MAX_GIF_BYTES and math.ceil(len(frames) / stride) > 1:
        stride = max(stride + 1, math.ceil(stride * len(data) / (0.9 * MAX_GIF_BYTES)))
        data = _encode_gif(frames, fps, stride)
    path.write_bytes(data)
    return {
        "path": str(path),
        "frames": len(frames[::stride]),
        "returns": returns,
        "lengths": lengths,
        "stride": stride,
        "bytes": len(data),
        "complete": complete,
    }


def play_run(
    run_dir: str | Path,
    gif_path: str | Path | None = None,
    episodes: int = 1,
    max_frames: int = 1000,
    fps: float = 30,
    seed: int = 0,
    env: str | Callable[[], gym.Env] | None = None,
    which: str = "last",
) -> dict[str, Any]:
    """Record ``run_dir/checkpoints/last.pt``'s deterministic policy to ``gif_path`` (default ``run_dir/play.gif``).

    ``which="best"`` plays ``checkpoints/best.pt`` instead (default GIF ``run_dir/play_best.gif``).

    ``env`` overrides the checkpoint's environment id (needed for runs on a custom env factory,
    which must then make its env with ``render_mode="rgb_array"``). A checkpoint id of the form
    ``module:Env`` is refused unless ``env`` is given: making it would import a module found beside the run.
    """
    from reciperl.io.rundir import artefact_name, run_checkpoint
    from reciperl.policies import load

    from reciperl.envs.registry import check_env_id_from_checkpoint

    if seed < 0:
        raise ValueError(f"--seed must be >= 0 (got {seed}); Gymnasium seeds are non-negative")
    run_dir = Path(run_dir)
    path = run_checkpoint(run_dir, which)
    policy = load(path)
    if env is None:  # a run's files never choose a module to import (``module:Env``): the caller names it
        check_env_id_from_checkpoint(policy.env_id, path)
    gif_path = run_dir / artefact_name("play.gif", which) if gif_path is None else gif_path
    return record_gif(policy.model, env or policy.env_id, gif_path, episodes=episodes, max_frames=max_frames,
                      fps=fps, seed=seed)
