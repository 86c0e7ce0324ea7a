"""Image observations of Gymnasium envs: channel order and scale by hand, the adapter's flat channel-first
vectors, PPO with the CNN encoder learning from images, and a loaded policy acting on raw images."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import reciperl
from reciperl.cli import main
from reciperl.envs.gym_adapter import EnvError, GymVecEnv
from reciperl.envs.image_obs import ImageObservation, image_observation
from reciperl_test_data import BrightSideEnv

IDS = {layout: f"reciperl-test/BrightSide-{layout}-v0" for layout in ("hwc", "chw", "hw")}
for _layout, _id in IDS.items():
    if _id not in gym.registry:
        gym.register(_id, entry_point="reciperl_test_data:BrightSideEnv", kwargs={"layout": _layout})

CNN = ["rollout.num_envs=8", "rollout.steps_per_env=64", "network.encoder=cnn", "network.cnn_filters=[8,16]",
       "network.cnn_kernels=[3,3]", "network.cnn_strides=[1,2]", "network.hidden=[32]"]
STEPS = 8 * 64 * 12


def test_channel_order_and_scale_by_hand():
    hwc = image_observation(gym.spaces.Box(0, 255, (3, 3, 2), np.uint8))  # the smallest dimension last: channels
    assert hwc == ImageObservation((3, 3, 2), True, 1 / 255) and hwc.shape == (2, 3, 3) and hwc.dim == 18
    x = np.arange(18, dtype=np.uint8).reshape(3, 3, 2)  # pixel (i, j), channel c holds 2(3i + j) + c
    want = np.array([0, 2, 4, 6, 8, 10, 12, 14, 16, 1, 3, 5, 7, 9, 11, 13, 15, 17], np.float32) / 255  # channel 0, then 1
    np.testing.assert_allclose(hwc.flatten(x), want, rtol=1e-6)
    batch = np.stack([x, x + 100])
    np.testing.assert_allclose(hwc.flatten(batch)[1], (want * 255 + 100) / 255, rtol=1e-6)
    assert torch.allclose(hwc.flatten(torch.as_tensor(batch)), torch.as_tensor(hwc.flatten(batch)))
    chw = image_observation(gym.spaces.Box(0.0, 1.0, (2, 3, 3), np.float32))  # channel-first floats: as they are
    assert chw == ImageObservation((2, 3, 3), False, 1.0) and chw.shape == (2, 3, 3)
    np.testing.assert_array_equal(chw.flatten(np.arange(18, dtype=np.float32).reshape(2, 3, 3)), np.arange(18))
    assert image_observation(gym.spaces.Box(0, 255, (5, 7), np.uint8)).shape == (1, 5, 7)
    assert image_observation(gym.spaces.Box(-1, 1, (4,))) is None
    with pytest.raises(EnvError, match="4 dimensions"):
        image_observation(gym.spaces.Box(0, 1, (2, 2, 2, 2)))
    with pytest.raises(ValueError, match=r"shape \(3, 3, 2\)"):
        hwc.flatten(np.zeros((2, 3, 3)))
    assert image_observation(gym.spaces.Box(0, 255, (2, 2, 2), np.uint8)).channels_last is False  # a tie: channel-first
    assert ImageObservation.from_dict(hwc.to_dict()) == hwc


@pytest.mark.parametrize("layout, shape", [("hwc", (1, 8, 8)), ("chw", (3, 8, 8)), ("hw", (1, 8, 8))])
def test_the_adapter_gives_flat_channel_first_vectors_with_an_image_block(layout, shape):
    env = GymVecEnv(lambda: BrightSideEnv(layout), 3)
    d = shape[0] * 64
    assert env.single_observation_space == gym.spaces.Box(0.0, 1.0, (d,), np.float32)
    assert env.obs_shapes == {"image": shape} and env.obs_layout == {"image": slice(0, d)}
    obs = env.reset(seed=0)
    twin = BrightSideEnv(layout)
    raw, _ = twin.reset(seed=0)
    assert obs.shape == (3, d) and torch.allclose(obs[0], torch.as_tensor(env.image_observation.flatten(raw)))
    img = obs[0].reshape(shape)  # what the CNN encoder reads: the bright column at the env's column
    assert torch.allclose(img[:, :, twin.column], torch.ones(shape[0], 8)) and float(img.min()) == pytest.approx(20 / 255)
    for _ in range(10):
        obs, _, _, trunc, info = env.step(torch.zeros(3, dtype=torch.long))
    assert bool(trunc.all()) and info["final_obs"].shape == (3, d) and float(info["final_obs"].max()) == 1.0


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    torch.set_num_threads(1)
    cnn = reciperl.train("ppo", env=IDS["hwc"], steps=STEPS, name="cnn", runs_dir=root, eval_episodes=10, overrides=CNN)
    return root, cnn


def test_ppo_learns_from_images_with_the_cnn(runs):
    # a random policy earns 5 (the std of a 10-episode mean is about 0.5), the right half every time 10
    _, cnn = runs
    assert cnn.eval["mean_return"] >= 9.0, cnn.eval


@pytest.mark.slow
def test_ppo_learns_from_channel_first_images_with_the_mlp(tmp_path):
    mlp = reciperl.train("ppo", env=IDS["chw"], steps=2 * STEPS, runs_dir=None, eval_episodes=10,
                         overrides=["rollout.num_envs=8", "rollout.steps_per_env=64"])
    assert mlp.eval["mean_return"] >= 9.0, mlp.eval


def test_a_loaded_policy_acts_on_raw_images_and_on_flat_vectors(runs):
    pol = reciperl.load(runs[0] / "cnn")
    assert pol.raw_images == ImageObservation((8, 8, 1), True, 1 / 255) and pol.image.shape == (1, 8, 8)
    env = BrightSideEnv("hwc")
    o, _ = env.reset(seed=3)
    ret = 0.0
    for _ in range(10):  # the raw env, one raw (8, 8, 1) uint8 image at a time
        a, state = pol.predict(o, deterministic=True)
        assert state is None and a.shape == ()
        o, r, *_ = env.step(int(a))
        ret += r
    assert ret >= 9
    raw = np.stack([env.reset(seed=s)[0] for s in range(6)])
    a_raw, _ = pol.predict(raw, deterministic=True)
    a_flat, _ = pol.predict(pol.raw_images.flatten(raw), deterministic=True)
    a_torch, _ = pol.predict(torch.as_tensor(raw), deterministic=True)
    assert a_raw.shape == (6,) and np.array_equal(a_raw, a_flat) and np.array_equal(a_torch.numpy(), a_raw)


def test_eval_play_and_export_of_an_image_policy(runs, capsys):
    run = runs[0] / "cnn"
    assert main(["eval", str(run), "--episodes", "3"]) == 0
    from reciperl.evaluate.play import play_run

    played = play_run(run, runs[0] / "p.gif", episodes=2)  # the rendered env's raw images, as training saw them
    assert played["returns"] and min(played["returns"]) >= 9, played["returns"]
    assert main(["export", str(run), "--onnx"]) == 0
    import onnxruntime

    sess = onnxruntime.InferenceSession(str(run / "policy.onnx"), providers=["CPUExecutionProvider"])
    pol = reciperl.load(run)
    raw = np.stack([BrightSideEnv("hwc").reset(seed=s)[0] for s in range(5)])
    flat = pol.raw_images.flatten(raw)  # the file takes the flat channel-first vectors
    (out,) = sess.run(["action"], {"obs": flat})
    assert np.array_equal(out, pol.predict(raw, deterministic=True)[0])


@pytest.mark.parametrize("mode", ["NEXT_STEP", "SAME_STEP"])
def test_a_vector_env_of_image_envs_gives_the_same_vectors(mode):
    from reciperl.envs.vector_adapter import GymVectorAdapter

    vec = gym.vector.SyncVectorEnv([lambda: BrightSideEnv("hwc")] * 3, autoreset_mode=getattr(gym.vector.AutoresetMode, mode))
    a, b = GymVectorAdapter(vec), GymVecEnv(lambda: BrightSideEnv("hwc"), 3)
    assert a.obs_shapes == b.obs_shapes and a.obs_layout == b.obs_layout and a.single_observation_space == b.single_observation_space
    assert torch.equal(a.reset(seed=1), b.reset(seed=1))
    for t in range(25):  # across two episode ends
        act = torch.tensor([t % 2, 1, 0])
        (oa, ra, _, tra, ia), (ob, rb, _, trb, ib) = a.step(act), b.step(act)
        assert torch.equal(oa, ob) and torch.equal(ra, rb) and torch.equal(tra, trb)
        if ib:
            assert torch.equal(ia["final_obs"][ib["done"]], ib["final_obs"][ib["done"]])
