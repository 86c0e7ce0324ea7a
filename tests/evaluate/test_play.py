"""GIF recording of the deterministic policy."""

from __future__ import annotations

import gymnasium as gym
import pytest

from reciperl.envs.gym_adapter import EnvError
from reciperl.learn.runner import Trainer
from reciperl.recipe import load_recipe

Image = pytest.importorskip("PIL.Image")
pytest.importorskip("pygame")

import importlib  # noqa: E402

# (a plain `import reciperl.evaluate.play as play` clashes with pytest's importlib-mode test package "evaluate")
play = importlib.import_module("reciperl.evaluate.play")

SMALL = {"train.total_steps": 128, "rollout.num_envs": 2, "rollout.steps_per_env": 64}


@pytest.fixture(scope="module")
def trainer() -> Trainer:
    t = Trainer(load_recipe("ppo", dict(SMALL)), "CartPole-v1")
    t.learn()
    return t


def _gif(path) -> tuple[int, int]:
    """(number of GIF frames, total duration in ms); decodes every frame."""
    with Image.open(path) as im:
        assert im.format == "GIF" and im.is_animated
        total = 0
        for i in range(im.n_frames):
            im.seek(i)
            im.load()
            total += im.info["duration"]
        return im.n_frames, total


def _frames(path, captured: int) -> int:
    # Pillow merges identical consecutive frames into one longer frame, so a GIF holds at most
    # the captured frames (never fewer than 2 here)
    n, _ = _gif(path)
    assert 2 <= n <= captured
    return n


def test_record_gif_cartpole(trainer, tmp_path):
    path = tmp_path / "gifs" / "cp.gif"
    rep = play.record_gif(trainer.model, "CartPole-v1", path, episodes=1, max_frames=40, fps=25)
    assert rep["path"] == str(path) and path.is_file()
    assert 2 <= rep["frames"] <= 40 and rep["stride"] == 1
    _frames(path, rep["frames"])
    assert _gif(path)[1] == 40 * rep["frames"]  # 25 fps, merged frames keep the timing
    with Image.open(path) as im:
        assert im.size == (600, 400) and im.info.get("loop") == 0
    # an episode finished within 40 frames is reported; one cut short is not
    assert len(rep["returns"]) == (1 if rep["complete"] else 0)


def test_record_gif_several_episodes_and_max_frames(trainer, tmp_path):
    rep = play.record_gif(trainer.model, "CartPole-v1", tmp_path / "a.gif", episodes=3, max_frames=15)
    assert rep["frames"] <= 15
    _frames(tmp_path / "a.gif", rep["frames"])
    full = play.record_gif(trainer.model, "CartPole-v1", tmp_path / "b.gif", episodes=2, max_frames=2000)
    assert full["complete"] and len(full["returns"]) == 2
    assert full["frames"] == sum(full["lengths"]) + 2  # reset frame + one per step, per episode
    assert all(r == float(n) for r, n in zip(full["returns"], full["lengths"]))  # CartPole: +1 a step


def test_gif_is_subsampled_to_the_size_limit(trainer, tmp_path, monkeypatch):
    full = play.record_gif(trainer.model, "CartPole-v1", tmp_path / "f.gif", max_frames=80)
    assert full["stride"] == 1
    limit = full["bytes"] // 3
    monkeypatch.setattr(play, "MAX_GIF_BYTES", limit)
    rep = play.record_gif(trainer.model, "CartPole-v1", tmp_path / "s.gif", max_frames=80)
    assert rep["stride"] > 1 and rep["bytes"] <= limit
    assert (tmp_path / "s.gif").stat().st_size == rep["bytes"]
    assert rep["frames"] == -(-full["frames"] // rep["stride"])
    # subsampled frames are shown longer: the playback time stays about that of the episode
    # (fps 30: delays dithered over GIF's 10 ms units, 33.3 ms a frame on average)
    assert abs(_gif(tmp_path / "f.gif")[1] - 1000 * full["frames"] / 30) <= 5
    assert abs(_gif(tmp_path / "s.gif")[1] - 1000 * full["frames"] / 30) <= 1000 * rep["stride"] / 30 + 5


def test_high_fps_is_subsampled_to_20ms_frames(trainer, tmp_path):
    rep = play.record_gif(trainer.model, "CartPole-v1", tmp_path / "h.gif", max_frames=30, fps=120)
    assert rep["stride"] == 3 and rep["frames"] == 10
    with Image.open(tmp_path / "h.gif") as im:
        for i in range(im.n_frames):
            im.seek(i)
            assert im.info["duration"] >= 20


def test_env_without_rgb_array_is_a_clear_error(trainer, tmp_path):
    def no_render() -> gym.Env:
        return gym.make("CartPole-v1")

    with pytest.raises(EnvError, match="rgb_array"):
        play.record_gif(trainer.model, no_render, tmp_path / "x.gif")
    assert not (tmp_path / "x.gif").exists()


def test_play_run(tmp_path):
    run = tmp_path / "run"
    Trainer(load_recipe("ppo", dict(SMALL)), "CartPole-v1", run_dir=run).learn()
    rep = play.play_run(run, episodes=1, max_frames=10)
    assert rep["path"] == str(run / "play.gif") and rep["frames"] == 10
    _frames(run / "play.gif", rep["frames"])
