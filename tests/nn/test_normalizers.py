"""Normalisers: exact moment merging, frozen in eval, saved with the model."""

import pytest
import torch

from reciperl.nn.normalizers import RewardScaler, RunningMeanStd


def test_merged_moments_equal_the_whole_batch():
    torch.manual_seed(0)
    x = torch.randn(1000, 3, dtype=torch.float64) * torch.tensor([1.0, 5.0, 0.1], dtype=torch.float64) + 3
    rms = RunningMeanStd((3,), prior_count=0.0)
    for chunk in x.split(137):
        rms.update(chunk)
    assert torch.allclose(rms.mean, x.mean(0), atol=1e-12)
    assert torch.allclose(rms.var, x.var(0, unbiased=False), atol=1e-10)
    assert rms.count == 1000


def test_hand_computed_merge():
    rms = RunningMeanStd((), prior_count=0.0)
    rms.update(torch.tensor([1.0, 3.0]))  # mean 2, var 1
    rms.update(torch.tensor([5.0]))  # all: [1, 3, 5]: mean 3, var 8/3
    assert torch.isclose(rms.mean, torch.tensor(3.0, dtype=torch.float64))
    assert torch.isclose(rms.var, torch.tensor(8 / 3, dtype=torch.float64))


def test_forward_never_updates_and_clips():
    rms = RunningMeanStd((2,), clip=1.0, prior_count=0.0)
    rms.update(torch.tensor([[0.0, 0.0], [2.0, 2.0]]))
    before = rms.state_dict()
    y = rms(torch.tensor([[100.0, 1.0]]))
    assert y[0, 0] == 1.0 and torch.isclose(y[0, 1], torch.tensor(0.0), atol=1e-6)
    assert all(torch.equal(before[k], rms.state_dict()[k]) for k in before)


def test_state_dict_round_trip():
    a = RunningMeanStd((4,))
    a.update(torch.randn(50, 4))
    b = RunningMeanStd((4,))
    b.load_state_dict(a.state_dict())
    x = torch.randn(3, 4)
    assert torch.equal(a(x), b(x))


def test_reward_scaler_uses_discounted_return_std_and_resets():
    s = RewardScaler(num_envs=1, gamma=0.5, clip=0.0, eps=0.0)
    s.rms.count.fill_(0.0)  # no prior, for exact hand arithmetic
    s(torch.tensor([1.0]), torch.tensor([False]))  # running return 1
    assert s.ret.item() == 1.0
    out2 = s(torch.tensor([1.0]), torch.tensor([True]))  # ret 1.5, then reset
    # returns seen: [1, 1.5] -> population var 0.0625, std 0.25: 1 / 0.25 = 4
    assert torch.isclose(out2, torch.tensor([4.0]))
    assert s.ret.item() == 0.0


def test_prior_keeps_the_first_sample_finite():
    rms = RunningMeanStd(())
    rms.update(torch.tensor([5.0]))
    assert rms.var > 0 and torch.isfinite(rms(torch.tensor([6.0])))


def test_std_floor_hand_computed():
    # feature 0: [0, 2] -> mean 1, var 1, std sqrt(1 + 1e-8) > floor 0.5: standardised as without a floor;
    # feature 1: [4, 4.02] -> mean 4.01, var 1e-4, std 0.01 < floor 0.5: divided by 0.5 instead of 0.01
    rms = RunningMeanStd((2,), eps=1e-8, prior_count=0.0, std_floor=0.5)
    rms.update(torch.tensor([[0.0, 4.0], [2.0, 4.02]], dtype=torch.float64))
    std = rms.std()
    assert torch.isclose(std[0], torch.tensor((1 + 1e-8) ** 0.5, dtype=torch.float64), rtol=0, atol=1e-15)
    assert std[1] == 0.5
    y = rms(torch.tensor([[3.0, 4.11]], dtype=torch.float64))
    assert torch.isclose(y[0, 0], torch.tensor(2.0 / (1 + 1e-8) ** 0.5, dtype=torch.float64), rtol=0, atol=1e-12)
    assert torch.isclose(y[0, 1], torch.tensor(0.1 / 0.5, dtype=torch.float64), rtol=0, atol=1e-12)  # not 0.1 / 0.01 = 10
    assert torch.isclose(rms.inverse(y)[0, 1], torch.tensor(4.11, dtype=torch.float64), rtol=0, atol=1e-12)


def test_std_floor_that_does_not_bind_changes_no_bit():
    torch.manual_seed(0)
    x = torch.randn(100, 3) * torch.tensor([1.0, 5.0, 0.2])
    plain, floored = RunningMeanStd((3,)), RunningMeanStd((3,), std_floor=0.1)  # every std here is above 0.1
    plain.update(x)
    floored.update(x)
    assert torch.equal(plain(x), floored(x))
    import pytest

    with pytest.raises(ValueError, match="std_floor=-1.0 must be >= 0"):
        RunningMeanStd((3,), std_floor=-1.0)


def test_until_stops_updates_once_the_moments_hold_that_many_samples():
    rms = RunningMeanStd((1,), until=3)
    rms.update(torch.tensor([[1.0], [3.0]]))  # count 2 + prior < 3: merged
    assert float(rms.count) == pytest.approx(2.0001)
    rms.update(torch.tensor([[5.0], [7.0]]))  # count < 3 before the call: merged (the check is before a batch)
    mean, var, count = rms.mean.clone(), rms.var.clone(), float(rms.count)
    assert mean.item() == pytest.approx(4.0, abs=1e-3) and count == pytest.approx(4.0001)
    rms.update(torch.tensor([[100.0]]))  # count >= 3: the moments stay
    assert torch.equal(rms.mean, mean) and torch.equal(rms.var, var) and float(rms.count) == count
    rms.count.fill_(1e-4)  # a reset (the imitation fit's refit) opens it again
    rms.update(torch.tensor([[2.0]]))
    assert rms.mean.item() == pytest.approx(2.0, abs=1e-3)
    with pytest.raises(ValueError, match="until"):
        RunningMeanStd((1,), until=-1)
