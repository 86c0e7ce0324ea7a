"""The CNN observation encoder: shapes (thesis LiDAR CNN, camera CNN), block routing, errors, gradients."""

from types import SimpleNamespace

import pytest
import torch
from torch import nn

from reciperl.nn.actor_critic import ActorCritic
from reciperl.nn.distributions import DiagGaussian
from reciperl.nn.encoders import ImageBlock, ImageEncoder, image_block
from reciperl.recipe import load_recipe
from reciperl.recipe.overrides import RecipeError


def _lidar_env():
    # BatchedNav(obs="lidar")'s description: 15 base values, then the (1, 36, 4) LiDAR block
    return SimpleNamespace(env_id="lidar-like", obs_layout={"base": slice(0, 15), "lidar": slice(15, 159)},
                           obs_shapes={"lidar": (1, 36, 4)})


def test_thesis_cnn_on_the_lidar_gives_320_features():
    enc = ImageEncoder(159, image_block(_lidar_env()), (32, 64, 64), (4, 3, 3), (2, 2, 2))
    assert enc.features == 64 * 5 * 1  # 36x4 -> 19x3 -> 10x2 -> 5x1 with kernel // 2 padding
    assert enc.out_dim == 15 + 320
    assert enc(torch.randn(7, 159)).shape == (7, 335)


def test_camera_cnn_shape():
    block = ImageBlock("camera", 15, 15 + 3 * 80 * 80, (3, 80, 80))
    enc = ImageEncoder(15 + 19200, block, (16, 32, 32), (8, 4, 3), (4, 2, 2))
    assert enc.features == 32 * 6 * 6  # 80 -> 21 -> 11 -> 6
    assert enc(torch.rand(2, 15 + 19200)).shape == (2, 15 + 1152)


def test_rest_passes_through_and_the_block_is_reshaped_channel_first():
    # a block in the middle of the observation: [a(2), image (2, 2, 3), b(1)]
    block = ImageBlock("img", 2, 14, (2, 2, 3))
    enc = ImageEncoder(15, block, (1,), (1,), (1,), activation="relu")
    conv = enc.cnn[0]
    with torch.no_grad():  # a 1x1 convolution that sums the two channels
        conv.weight.fill_(1.0)
        conv.bias.zero_()
    x = torch.arange(15.0).reshape(1, 15)
    out = enc(x)
    img = x[0, 2:14].reshape(2, 2, 3)
    assert torch.equal(out[0, :3], torch.tensor([0.0, 1.0, 14.0]))  # the rest, in order
    assert torch.equal(out[0, 3:], (img[0] + img[1]).flatten())


def test_image_block_errors_name_the_fix():
    with pytest.raises(ValueError, match="encoder=flat"):
        image_block(SimpleNamespace(env_id="CartPole-v1"))
    two = SimpleNamespace(obs_layout={"a": slice(0, 4), "b": slice(4, 8)}, obs_shapes={"a": (1, 2, 2), "b": (1, 2, 2)})
    with pytest.raises(ValueError, match="cnn_block"):
        image_block(two)
    assert image_block(two, "b") == ImageBlock("b", 4, 8, (1, 2, 2))
    with pytest.raises(ValueError, match="image blocks a, b"):
        image_block(two, "c")
    with pytest.raises(ValueError, match="does not fill"):
        ImageBlock("x", 0, 10, (1, 3, 3))


def test_actor_critic_with_cnn_trunks_trains_the_convolutions():
    r = load_recipe("thesis-nav-ppo", ["network.encoder=cnn", "network.hidden=[32]", "network.shared=false"])
    m = ActorCritic(159, DiagGaussian(4), r.network, r.noise, r.code_level, image_block(_lidar_env()))
    assert isinstance(m.actor_trunk[0], ImageEncoder) and isinstance(m.critic_trunk[0], ImageEncoder)
    assert m.actor_trunk[0] is not m.critic_trunk[0]  # separate networks, each with its CNN
    params, v = m(torch.randn(5, 159))
    assert params.shape == (5, 8) and v.shape == (5,)
    (params.sum() + v.sum()).backward()
    conv = m.actor_trunk[0].cnn[0]
    assert isinstance(conv, nn.Conv2d) and conv.weight.grad is not None and conv.weight.grad.abs().sum() > 0
    assert any(p is conv.weight for p in m.policy_parameters())
    assert any(p is m.critic_trunk[0].cnn[0].weight for p in m.value_parameters())


def test_cnn_without_an_image_block_is_a_clear_error():
    r = load_recipe("thesis-nav-ppo", ["network.encoder=cnn"])
    with pytest.raises(ValueError, match="image block"):
        ActorCritic(159, DiagGaussian(4), r.network, r.noise, r.code_level)


def test_cnn_layer_lists_must_match():
    with pytest.raises(RecipeError, match="same number"):
        load_recipe("ppo", ["network.cnn_filters=[8,8]"])


def _cnn_trainer():
    from reciperl.learn.runner import Trainer

    over = {"network.hidden": (32,), "rollout.num_envs": 8, "rollout.steps_per_env": 8, "train.total_steps": 128,
            "update.epochs": 1}
    t = Trainer(load_recipe("thesis-nav-ppo", over), "reciperl/NavSpikesLidar-v0")
    t.learn()
    return t


def test_thesis_preset_trains_its_cnn_on_lidar_navigation():
    t = _cnn_trainer()
    enc = t.model.actor_trunk[0]
    assert isinstance(enc, ImageEncoder) and enc.block.name == "lidar" and enc.features == 320
    fresh = ActorCritic(163, DiagGaussian(4), t.recipe.network, t.recipe.noise, t.recipe.code_level, enc.block)
    fresh.load_state_dict(t.model.state_dict())  # same architecture: a checkpoint reloads
    obs = torch.randn(3, 163)
    assert torch.equal(fresh.act_deterministic(obs), t.model.act_deterministic(obs))


def test_cnn_policy_exports_to_onnx_with_parity(tmp_path):
    pytest.importorskip("onnxruntime")
    from reciperl.io.export import export_onnx

    rep = export_onnx(_cnn_trainer().model, tmp_path / "cnn.onnx")
    assert rep["format"] == "onnx" and rep["max_abs_diff"] < 1e-4


def test_camera_preset_builds_its_cnn_on_the_camera_block():
    from reciperl.learn.runner import Trainer

    over = {"network.hidden": (16,), "rollout.num_envs": 2, "rollout.steps_per_env": 4, "train.total_steps": 8,
            "update.epochs": 1, "update.minibatches": 1}
    t = Trainer(load_recipe("thesis-nav-camera-ppo", over), "reciperl/NavSpikesCamera-v0")
    t.learn()
    enc = t.model.actor_trunk[0]
    assert enc.block == ImageBlock("camera", 19, 19 + 19200, (3, 80, 80)) and enc.features == 32 * 6 * 6


# -- network.cnn_impl: the same convolutions computed three ways --
from reciperl.nn.encoders import CNN_IMPLS  # noqa: E402


def _twins(obs_dim, block, filters, kernels, strides, impl):
    torch.manual_seed(0)
    ref = ImageEncoder(obs_dim, block, filters, kernels, strides)
    other = ImageEncoder(obs_dim, block, filters, kernels, strides, impl=impl)
    other.load_state_dict(ref.state_dict())  # the same parameters under both names
    return ref, other


def _grads(enc, x):
    enc.zero_grad()
    x = x.clone().requires_grad_(True)
    out = enc(x)
    (out * torch.linspace(-1, 1, out.shape[-1])).sum().backward()
    return out.detach(), x.grad, [p.grad.clone() for p in enc.parameters()]


@pytest.mark.parametrize("impl", [i for i in CNN_IMPLS if i != "conv2d"])
@pytest.mark.parametrize("case", ["lidar", "camera"])
def test_cnn_impls_match_conv2d_outputs_and_gradients(impl, case):
    if case == "lidar":  # the thesis layers on the (1, 36, 4) LiDAR block
        args = (159, image_block(_lidar_env()), (32, 64, 64), (4, 3, 3), (2, 2, 2))
        x = torch.randn(64, 159)
    else:  # the camera preset's layers on a (3, 80, 80) block in the middle of the observation
        args = (15 + 19200 + 4, ImageBlock("camera", 15, 15 + 19200, (3, 80, 80)), (16, 32, 32), (8, 4, 3), (4, 2, 2))
        x = torch.rand(3, 15 + 19200 + 4)
    ref, other = _twins(*args, impl)
    out_r, gx_r, gp_r = _grads(ref, x)
    out_o, gx_o, gp_o = _grads(other, x)
    assert out_o.shape == out_r.shape
    torch.testing.assert_close(out_o, out_r, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(gx_o, gx_r, rtol=1e-4, atol=1e-5)
    for a, b in zip(gp_o, gp_r):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def test_cnn_impl_checkpoints_are_interchangeable():
    r = load_recipe("thesis-nav-ppo", ["network.hidden=[32]"])
    block = image_block(_lidar_env())
    torch.manual_seed(1)
    conv = ActorCritic(159, DiagGaussian(4), r.network, r.noise, r.code_level, block)
    r2 = load_recipe("thesis-nav-ppo", ["network.hidden=[32]", "network.cnn_impl=im2col"])
    im2col = ActorCritic(159, DiagGaussian(4), r2.network, r2.noise, r2.code_level, block)
    sd = conv.state_dict()
    assert list(im2col.state_dict()) == list(sd)
    assert all(im2col.state_dict()[k].shape == v.shape for k, v in sd.items())
    im2col.load_state_dict(sd)
    assert im2col.actor_trunk[0].impl == "im2col"
    obs = torch.randn(6, 159)
    torch.testing.assert_close(im2col.act_deterministic(obs), conv.act_deterministic(obs), rtol=1e-4, atol=1e-5)
    conv.load_state_dict(im2col.state_dict())  # and back


def test_cnn_impl_round_trips_through_the_recipe_and_refuses_bad_values(tmp_path):
    from reciperl.recipe import from_dict, to_dict, to_yaml

    r = load_recipe("thesis-nav-ppo", ["network.cnn_impl=im2col"])
    assert r.network.cnn_impl == "im2col" and load_recipe("thesis-nav-ppo").network.cnn_impl == "channels_last"
    assert from_dict(to_dict(r)) == r
    p = tmp_path / "r.yaml"
    p.write_text(to_yaml(r))
    assert load_recipe(str(p)) == r
    with pytest.raises(RecipeError, match="network.cnn_impl='im2cool' is not valid; choose one of conv2d, channels_last, im2col"):
        load_recipe("thesis-nav-ppo", ["network.cnn_impl=im2cool"])
    with pytest.raises(ValueError, match="cnn_impl='fft'"):
        ImageEncoder(159, image_block(_lidar_env()), (8,), (3,), (1,), impl="fft")


def test_one_concatenation_is_bit_identical_to_the_two_step_one():
    # the forward concatenates [before, after, features] once; the old two-step cat gave the same bits
    block = ImageBlock("img", 3, 3 + 36 * 4, (1, 36, 4))
    enc = ImageEncoder(3 + 144 + 5, block, (8, 8), (4, 3), (2, 2))
    x = torch.randn(9, 152)
    old = torch.cat((torch.cat((x[:, :3], x[:, 147:]), -1), enc.cnn(x[:, 3:147].reshape(9, 1, 36, 4)).flatten(1)), -1)
    assert torch.equal(enc(x), old)


# -- network.cnn_periodic_padding: the LiDAR's azimuths wrap around --
def _ring(h=36, w=4, offset=3):
    return ImageBlock("lidar", offset, offset + h * w, (1, h, w), periodic=(1,))


def test_circular_padding_hand_computed():
    # one 3x3 filter of ones on a (1, 4, 1) ring: row i sums rows i-1, i, i+1 modulo 4 (the width is zero-padded)
    block = ImageBlock("ring", 0, 4, (1, 4, 1), periodic=(1,))
    x = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    out = {}
    for mode in ("circular", "zeros"):
        enc = ImageEncoder(4, block, (1,), (3,), (1,), periodic_padding=mode)
        with torch.no_grad():
            enc.cnn[0].weight.fill_(1.0)
            enc.cnn[0].bias.zero_()
        out[mode] = enc(x)[0]
    assert torch.equal(out["circular"], torch.tensor([4 + 1 + 2, 1 + 2 + 3, 2 + 3 + 4, 3 + 4 + 1.0]))
    assert torch.equal(out["zeros"], torch.tensor([1 + 2, 1 + 2 + 3, 2 + 3 + 4, 3 + 4.0]))


@pytest.mark.parametrize("impl", CNN_IMPLS)
def test_a_rotated_scan_rotates_the_stride_one_feature_map(impl):
    # stride 1, odd and even kernels: every layer keeps the 36 azimuth rows, so rotating the scan by
    # k azimuths rotates the whole feature map by k rows, exactly (up to float rounding)
    torch.manual_seed(0)
    enc = ImageEncoder(3 + 144, _ring(), (4, 5), (3, 4), (1, 1), impl=impl)
    assert enc.wrap == (True, False)
    scan = torch.rand(5, 1, 36, 4)
    feats = lambda s: enc.image_features(s).reshape(5, 5, 36, -1)  # noqa: E731 - [N, C, azimuth, elevation]
    base = feats(scan)
    for k in (1, 7, 35):
        torch.testing.assert_close(feats(torch.roll(scan, k, dims=2)), torch.roll(base, k, dims=2), rtol=0, atol=1e-5)


def test_a_scan_rotated_by_two_rotates_the_thesis_first_layer_by_one_row():
    # the thesis's first layer (4x4, stride 2) maps the ring of 36 azimuths to a ring of 18 rows
    torch.manual_seed(0)
    enc = ImageEncoder(3 + 144, _ring(), (32, 64, 64), (4, 3, 3), (2, 2, 2))
    assert enc.features == 64 * 5 * 1  # 36 -> 18 -> 9 -> 5 azimuth rows, 4 -> 3 -> 2 -> 1 elevations
    conv, act = enc._layers()[0]
    first = lambda s: act(conv(enc._pad(s, 0, 2, zeros=False)))  # noqa: E731
    scan = torch.rand(3, 1, 36, 4)
    base = first(scan)
    assert base.shape == (3, 32, 18, 3)
    for j in (1, 5):
        torch.testing.assert_close(first(torch.roll(scan, 2 * j, dims=2)), torch.roll(base, j, dims=2), rtol=0, atol=1e-5)


@pytest.mark.parametrize("impl", [i for i in CNN_IMPLS if i != "conv2d"])
def test_cnn_impls_agree_under_circular_padding(impl):
    torch.manual_seed(0)
    ref = ImageEncoder(3 + 144 + 2, _ring(), (8, 8, 8), (4, 3, 3), (2, 2, 2))
    other = ImageEncoder(3 + 144 + 2, _ring(), (8, 8, 8), (4, 3, 3), (2, 2, 2), impl=impl)
    other.load_state_dict(ref.state_dict())
    x = torch.randn(6, 149)
    out_r, gx_r, _ = _grads(ref, x)
    out_o, gx_o, _ = _grads(other, x)
    torch.testing.assert_close(out_o, out_r, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(gx_o, gx_r, rtol=1e-4, atol=1e-5)


def test_zeros_padding_on_a_ring_is_the_padding_of_before_bit_for_bit():
    torch.manual_seed(0)
    old = ImageEncoder(3 + 144, ImageBlock("lidar", 3, 147, (1, 36, 4)), (32, 64, 64), (4, 3, 3), (2, 2, 2))
    zeros = ImageEncoder(3 + 144, _ring(), (32, 64, 64), (4, 3, 3), (2, 2, 2), periodic_padding="zeros")
    zeros.load_state_dict(old.state_dict())
    x = torch.randn(4, 147)
    assert zeros.wrap == (False, False) and torch.equal(zeros(x), old(x))
    with pytest.raises(ValueError, match="cnn_periodic_padding='wrap' is not valid; choose one of circular, zeros"):
        ImageEncoder(3 + 144, _ring(), (8,), (3,), (1,), periodic_padding="wrap")
    with pytest.raises(ValueError, match="periodic axes"):
        ImageBlock("x", 0, 4, (1, 2, 2), periodic=(0,))


def test_the_lidar_env_marks_its_azimuths_periodic_and_the_camera_has_none():
    from reciperl.envs.registry import make_vec_env

    assert image_block(make_vec_env("reciperl/NavSpikesLidar-v0", 1)).periodic == (1,)
    assert image_block(make_vec_env("reciperl/NavSpikesDistill-v0", 1), "lidar").periodic == (1,)
    assert image_block(make_vec_env("reciperl/NavSpikesCamera-v0", 1)).periodic == ()


def test_a_checkpoint_saved_before_periodic_padding_loads_zero_padded(tmp_path):
    # a run saved with zero padding, its recipe and policy spec stripped of what older reciperl did not
    # write: reciperl.load and Trainer.from_checkpoint rebuild it zero-padded, acting as it did
    from reciperl.io.checkpoint import load_checkpoint, save_checkpoint
    from reciperl.learn.runner import Trainer
    from reciperl.policies import load

    over = {"network.hidden": (16,), "rollout.num_envs": 2, "rollout.steps_per_env": 4, "train.total_steps": 8,
            "update.epochs": 1, "update.minibatches": 1, "network.cnn_periodic_padding": "zeros"}
    t = Trainer(load_recipe("thesis-nav-ppo", over), "reciperl/NavSpikesLidar-v0", run_dir=tmp_path / "run")
    t.learn()
    ckpt = tmp_path / "run" / "checkpoints" / "last.pt"
    sd = load_checkpoint(ckpt)
    del sd["recipe"]["network"]["cnn_periodic_padding"]
    del sd["policy"]["image"]["periodic"]
    save_checkpoint(sd, ckpt)
    obs = torch.randn(3, 163)
    want = t.model.act_deterministic(obs)
    pol = load(ckpt)
    assert pol.model.actor_trunk[0].wrap == (False, False)
    assert torch.equal(pol.model.act_deterministic(obs), want)
    again = Trainer.from_checkpoint(ckpt)
    assert again.recipe.network.cnn_periodic_padding == "zeros" and again.model.actor_trunk[0].wrap == (False, False)
    assert torch.equal(again.model.act_deterministic(obs), want)
    # the same file read as a new run's recipe would be circular: the two differ
    fresh = load_recipe("thesis-nav-ppo", {k: v for k, v in over.items() if k != "network.cnn_periodic_padding"})
    assert fresh.network.cnn_periodic_padding == "circular"
