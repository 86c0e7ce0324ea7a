"""TensorBoard events read back: CleanRL's / SB3's tags, one event per finished episode at its step, the recipe
as HParams and as a text panel, and metrics.csv's columns unchanged."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from reciperl.api import finish
from reciperl.learn.runner import Trainer
from reciperl.recipe import load_recipe
from reciperl.recipe.overrides import to_yaml

event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")

# one env copy: the step at which the j-th episode ends is the sum of the first j lengths (hand-checkable)
RECIPE = {"train.total_steps": 384, "rollout.num_envs": 1, "rollout.steps_per_env": 128, "train.eval_every": 1,
          "train.eval_episodes": 2, "network.hidden": [16]}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("tb") / "run"
    t = Trainer(load_recipe("ppo", RECIPE), "CartPole-v1", run_dir=run_dir)
    finish(t)
    ea = event_accumulator.EventAccumulator(str(run_dir), size_guidance={"scalars": 0, "tensors": 0})
    ea.Reload()
    return run_dir, t, ea


def _scalars(ea, tag: str) -> list[tuple[int, float]]:
    return [(e.step, e.value) for e in ea.Scalars(tag)]


def test_the_tags_are_cleanrls_and_sb3s(run):
    _, _, ea = run
    tags = set(ea.Tags()["scalars"])
    want = {"charts/SPS", "charts/learning_rate", "losses/policy_loss", "losses/value_loss", "losses/entropy",
            "losses/approx_kl", "losses/clipfrac", "losses/explained_variance", "eval/mean_reward",
            "rollout/ep_rew_mean", "rollout/ep_len_mean", "charts/episodic_return", "charts/episodic_length"}
    assert want <= tags, want - tags
    assert not {"charts/sps", "losses/policy", "losses/value", "eval/mean_return"} & tags  # the CSV names stay in the CSV
    assert [s for s, _ in _scalars(ea, "charts/SPS")] == [128, 256, 384]
    # the last evaluation (the final one, logged by finish) is the run's eval.json score
    import json

    assert _scalars(ea, "eval/mean_reward")[-1][1] == pytest.approx(json.loads((run[0] / "eval.json").read_text())["mean_return"])


def test_one_event_per_finished_episode_at_the_step_it_ended(run):
    _, t, ea = run
    rets, lens = _scalars(ea, "charts/episodic_return"), _scalars(ea, "charts/episodic_length")
    assert len(rets) == len(lens) == t.episodes > 3
    # CartPole pays 1 per step: return == length; one env copy: episode j ends at step len_1 + ... + len_j
    assert [r for _, r in rets] == [n for _, n in lens]
    assert [s for s, _ in rets] == list(np.cumsum([int(n) for _, n in lens]))
    # the iteration's rollout/ep_rew_mean is the mean of the (at most 100) episodes ended by its step
    for step, mean in _scalars(ea, "rollout/ep_rew_mean"):
        done = [r for s, r in rets if s <= step][-100:]
        assert mean == pytest.approx(float(np.mean(done)), rel=1e-6)


def test_the_recipe_is_logged_as_hparams_and_as_text(run):
    from tensorboard.plugins.hparams import plugin_data_pb2

    _, t, ea = run
    content = ea.PluginTagToContent("hparams")
    data = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/session_start_info"])
    hp = data.session_start_info.hparams
    assert hp["lr.lr"].number_value == pytest.approx(t.recipe.lr.lr)
    assert hp["rollout.num_envs"].number_value == 1
    assert hp["network.hidden"].string_value == "[16]"
    exp = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/experiment"]).experiment
    assert {m.name.tag for m in exp.metric_infos} == {"eval/mean_reward", "rollout/ep_rew_mean"}
    (text,) = ea.Tensors("recipe/text_summary")
    shown = text.tensor_proto.string_val[0].decode()
    assert shown == "\n".join("    " + line for line in to_yaml(t.recipe).splitlines())


def test_metrics_csv_keeps_its_columns(run):
    run_dir, _, _ = run
    with (run_dir / "metrics.csv").open() as f:
        header = next(csv.reader(f))
    assert {"charts/sps", "losses/policy", "losses/value", "charts/episodic_return", "eval/mean_return"} <= set(header)
    assert not {"charts/SPS", "losses/policy_loss", "rollout/ep_rew_mean"} & set(header)
