"""MultiDiscrete and MultiBinary action spaces end to end: learning, evaluation, load + predict, checkpoints,
resume, export, and one clear line for the action spaces that are not supported."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import reciperl
from reciperl.cli import main
from reciperl.envs.gym_adapter import EnvError, GymVecEnv
from reciperl.io.checkpoint import load_checkpoint
from reciperl.learn.learner import make_distribution
from reciperl.nn.distributions import Bernoulli, MultiCategorical
from reciperl_test_data import DictActionEnv, TargetEnv

MD_ID, MB_ID, DICT_ID = "reciperl-test/TargetMultiDiscrete-v0", "reciperl-test/TargetMultiBinary-v0", "reciperl-test/DictAction-v0"
MB6_ID = "reciperl-test/TargetMultiBinary6-v0"  # 6 observations, as MD_ID has: only the actions differ
for _id, _kw in ((MD_ID, {"kind": "multi_discrete", "nvec": (3, 3)}), (MB_ID, {"kind": "multi_binary", "nvec": (2, 2, 2, 2)}),
                 (MB6_ID, {"kind": "multi_binary", "nvec": (2,) * 6})):
    if _id not in gym.registry:
        gym.register(_id, entry_point="reciperl_test_data:TargetEnv", kwargs=_kw)
if DICT_ID not in gym.registry:
    gym.register(DICT_ID, entry_point="reciperl_test_data:DictActionEnv")

# 16 iterations of 8 envs x 64 steps: a few seconds on one core
FAST = ["rollout.num_envs=8", "rollout.steps_per_env=64"]
STEPS = 8 * 64 * 16


def test_the_action_distribution_of_each_space():
    d = make_distribution(gym.spaces.MultiDiscrete([3, 4]))
    assert isinstance(d, MultiCategorical) and d.nvec == (3, 4) and d.param_dim == 7
    b = make_distribution(gym.spaces.MultiBinary(5))
    assert isinstance(b, Bernoulli) and b.param_dim == 5 and b.action_shape == (5,)
    with pytest.raises(ValueError, match="MultiDiscrete"):
        make_distribution(gym.spaces.MultiDiscrete([[2, 2], [2, 2]]))


def test_the_adapter_steps_integer_action_rows_in_the_space():
    for kind, width in (("multi_discrete", 2), ("multi_binary", 4)):
        env = GymVecEnv(lambda: TargetEnv(kind, (3, 3) if kind == "multi_discrete" else (2, 2, 2, 2)), 3)
        env.reset(seed=0)
        for _ in range(12):  # past an auto-reset; the env asserts every action is in its space
            a = torch.as_tensor(np.stack([e.action_space.sample() for e in env.envs]), dtype=torch.long)
            assert a.shape == (3, width)
            env.step(a)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    torch.set_num_threads(1)
    md = reciperl.train("ppo", env=MD_ID, steps=STEPS, name="md", runs_dir=root, eval_episodes=10, overrides=FAST)
    mb = reciperl.train("ppo", env=MB_ID, steps=STEPS, name="mb", runs_dir=root, eval_episodes=10, overrides=FAST)
    return root, md, mb


def test_ppo_learns_multi_discrete(runs):
    # MultiDiscrete([3, 3]), 10 steps, 1 per matched component: a uniformly random policy earns
    # 10 * (1/3 + 1/3) = 6.67 on average (std of a 10-episode mean about 0.6), matching every target 20
    _, md, _ = runs
    assert md.eval["mean_return"] > 16.0, md.eval


def test_ppo_learns_multi_binary(runs):
    # MultiBinary(4), 10 steps, 1 per matched bit: a uniformly random policy earns 10 * 4 * 1/2 = 20 on
    # average (std of a 10-episode mean about 1), matching every bit 40
    _, _, mb = runs
    assert mb.eval["mean_return"] > 34.0, mb.eval


@pytest.mark.parametrize("which, space, width", [("md", gym.spaces.MultiDiscrete([3, 3]), 2), ("mb", gym.spaces.MultiBinary(4), 4)])
def test_load_and_predict_give_actions_in_the_space(runs, which, space, width):
    root = runs[0]
    ckpt = root / which / "checkpoints" / "last.pt"
    sd = load_checkpoint(ckpt)  # safe (weights_only) loading reads the spec: it is plain containers
    assert sd["policy"]["action_space"]["type"] == ("multi_discrete" if which == "md" else "multi_binary")
    pol = reciperl.load(root / which)
    assert pol.action_space == space
    d = pol.observation_dim
    obs = np.random.default_rng(0).uniform(0, 1, (5, d)).astype(np.float32)
    for deterministic in (True, False):
        a, state = pol.predict(obs, deterministic=deterministic)
        assert state is None and isinstance(a, np.ndarray) and a.shape == (5, width) and a.dtype == space.dtype
        assert all(space.contains(x) for x in a)
    one, _ = pol.predict(obs[0], deterministic=True)
    assert one.shape == (width,) and space.contains(one)
    t, _ = pol.predict(torch.as_tensor(obs), deterministic=True)
    assert isinstance(t, torch.Tensor) and t.shape == (5, width) and t.dtype == torch.int64
    env = TargetEnv("multi_discrete" if which == "md" else "multi_binary", (3, 3) if which == "md" else (2, 2, 2, 2))
    o, _ = env.reset(seed=1)
    ret = 0.0
    for _ in range(10):  # the loaded policy plays a whole episode of the raw env, and matches the targets
        o, r, *_ = env.step(pol.predict(o, deterministic=True)[0])
        ret += r
    assert ret >= 0.8 * 10 * width


@pytest.mark.parametrize("which", ["md", "mb"])
def test_eval_resume_and_export_through_the_cli(runs, which, capsys):
    run = runs[0] / which
    assert main(["eval", str(run), "--episodes", "3"]) == 0
    assert json.loads((run / "eval.json").read_text())["episodes"] == 3
    with pytest.warns(UserWarning, match="cannot be restored exactly"):  # a custom env's state is not saved
        assert main(["resume", str(run), "--steps", str(STEPS + 8 * 64), "--no-progress", "--eval-episodes", "2"]) == 0
    assert f"-> {STEPS + 8 * 64} from step {STEPS}" in capsys.readouterr().err
    assert main(["export", str(run), "--onnx", "--torchscript"]) == 0
    import onnxruntime

    sess = onnxruntime.InferenceSession(str(run / "policy.onnx"), providers=["CPUExecutionProvider"])
    meta = sess.get_modelmeta().custom_metadata_map
    assert meta["action_space"] == ("multi_discrete" if which == "md" else "multi_binary")
    pol = reciperl.load(run)
    obs = np.random.default_rng(1).uniform(0, 1, (7, pol.observation_dim)).astype(np.float32)
    (out,) = sess.run(["action"], {"obs": obs})
    want = pol.predict(obs, deterministic=True)[0]
    assert out.shape == want.shape and out.dtype == np.int64 and np.array_equal(out, want)
    ts = torch.jit.load(str(run / "policy.pt"))
    assert torch.equal(ts(torch.as_tensor(obs)), torch.as_tensor(want, dtype=torch.int64))


def test_resume_on_an_env_with_other_actions_is_one_line(runs, capsys):
    run = runs[0] / "md"
    assert main(["resume", str(run), "--env", MB6_ID, "--steps", str(2 * STEPS), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err and err.count("\n") == 1
    assert "MultiDiscrete([3, 3])" in err and "MultiBinary(6)" in err, err


def test_an_unsupported_action_space_is_one_clear_line(tmp_path, capsys):
    with pytest.raises(EnvError, match="not supported; supported action spaces are Discrete, MultiDiscrete, MultiBinary"):
        GymVecEnv(lambda: DictActionEnv(), 1)
    assert main(["train", "ppo", "--env", DICT_ID, "--steps", "64", "--runs-dir", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "ActionWrapper" in err and "Traceback" not in err and err.count("\n") == 1
    with pytest.raises(EnvError, match="does not start at 0"):
        GymVecEnv(lambda: _Started(), 1)


class _Started(TargetEnv):
    def __init__(self) -> None:
        super().__init__()
        self.action_space = gym.spaces.MultiDiscrete([3, 3], start=[1, 0])
