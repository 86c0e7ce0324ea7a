"""Minari datasets: an expert's episodes recorded as whole transitions, read back as BC labels, BC from
them through the CLI, and one clear line for a missing or existing dataset."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from reciperl.cli import main
from reciperl.experts.lqr import CartPoleLQR
from reciperl.imitation.dataset import DatasetError, load_dataset
from reciperl.imitation.minari_io import load_minari, record_minari

minari = pytest.importorskip("minari")  # the dev extra installs it: `make test` runs these


@pytest.fixture(autouse=True)
def datasets_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path / "minari"


def test_recorded_episodes_are_the_env_s_transitions_and_read_back_as_labels():
    expert = CartPoleLQR()
    ds = record_minari(expert, "CartPole-v1", 3, "reciperl-test/cartpole-lqr-v0", seed=5)
    assert ds.total_episodes == 3 and ds.spec.env_spec.id == "CartPole-v1"
    episodes = list(minari.load_dataset("reciperl-test/cartpole-lqr-v0").iterate_episodes())
    for k, ep in enumerate(episodes):  # replay each episode on a fresh env with its seed: the same transitions
        env = gym.make("CartPole-v1")
        o, _ = env.reset(seed=5 + k)
        np.testing.assert_array_equal(ep.observations[0], o)
        for t, a in enumerate(ep.actions):
            assert int(a) == int(expert(torch.as_tensor(ep.observations[t][None]))[0])  # the expert's action
            o, r, te, tr, _ = env.step(int(a))
            np.testing.assert_array_equal(ep.observations[t + 1], o)
            assert ep.rewards[t] == r and ep.terminations[t] == te and ep.truncations[t] == tr
        assert len(ep.observations) == len(ep.actions) + 1 and (ep.terminations[-1] or ep.truncations[-1])
    d = load_dataset("minari:reciperl-test/cartpole-lqr-v0", env_id="CartPole-v1", observation_dim=4)
    steps = sum(len(ep.actions) for ep in episodes)
    assert len(d) == steps and d.num_episodes == 3 and int(d.episode_start.sum()) == 3
    first = episodes[0]
    n0 = len(first.actions)
    assert torch.equal(d.obs[:n0], torch.as_tensor(first.observations[:-1], dtype=torch.float32))  # each action's state
    assert torch.equal(d.expert_actions[:n0], torch.as_tensor(first.actions, dtype=torch.int64))
    assert bool(d.expert_acted.all()) and bool((d.round == 0).all()) and d.provenance["expert"].startswith("minari:")


def test_bc_from_a_minari_dataset_through_the_cli(tmp_path, capsys):
    assert main(["collect", "--expert", "lqr", "--env", "CartPole-v1", "--episodes", "2", "--minari", "reciperl-test/lqr-v0"]) == 0
    out = capsys.readouterr().out
    assert "Minari dataset written" in out and "1,000" in out  # two 500-step episodes
    assert main(["imitate", "bc", "--dataset", "minari:reciperl-test/lqr-v0", "--env", "CartPole-v1", "--name", "b",
                 "--runs-dir", str(tmp_path / "runs"), "--no-progress", "--eval-episodes", "3",
                 "--set", "imitation.epochs=30", "--set", "imitation.eval_episodes=1"]) == 0
    import json

    assert json.loads((tmp_path / "runs" / "b" / "eval.json").read_text())["mean_return"] > 400  # the LQR's 500 cloned


def test_a_missing_or_existing_minari_dataset_is_one_line(tmp_path, capsys):
    with pytest.raises(DatasetError, match="no local Minari dataset nobody/none-v0"):
        load_minari("nobody/none-v0")
    record_minari(CartPoleLQR(), "CartPole-v1", 1, "reciperl-test/once-v0")
    with pytest.raises(DatasetError, match="exists"):
        record_minari(CartPoleLQR(), "CartPole-v1", 1, "reciperl-test/once-v0")
    with pytest.raises(DatasetError, match="recorded on CartPole-v1, not Acrobot-v1"):
        load_dataset("minari:reciperl-test/once-v0", env_id="Acrobot-v1")
    assert main(["imitate", "bc", "--dataset", "minari:nobody/none-v0", "--env", "CartPole-v1",
                 "--runs-dir", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "reciperl collect" in err
