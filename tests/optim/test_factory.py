import pytest
import torch

from reciperl.optim import OPTIMIZERS, make_optimizer


def _params():
    return [torch.nn.Parameter(torch.ones(3))]


def test_adam():
    opt = make_optimizer("adam", _params(), lr=3e-4, eps=1e-5)
    assert isinstance(opt, torch.optim.Adam)
    assert opt.defaults["lr"] == 3e-4 and opt.defaults["eps"] == 1e-5


def test_sgd():
    opt = make_optimizer("SGD", _params(), lr=3e-3, eps=1e-8, momentum=0.9)
    assert isinstance(opt, torch.optim.SGD)
    assert opt.defaults["lr"] == 3e-3 and opt.defaults["momentum"] == 0.9


def test_rmsprop():
    opt = make_optimizer("rmsprop", _params(), lr=7e-4, eps=1e-5, alpha=0.9)
    assert isinstance(opt, torch.optim.RMSprop)
    assert (opt.defaults["lr"], opt.defaults["eps"], opt.defaults["alpha"], opt.defaults["momentum"]) == (
        7e-4,
        1e-5,
        0.9,
        0.0,
    )


@pytest.mark.parametrize("kind", OPTIMIZERS)
def test_each_kind_steps(kind):
    p = _params()
    opt = make_optimizer(kind, p, lr=0.1, eps=1e-8)
    p[0].sum().backward()
    opt.step()
    assert (p[0] < 1.0).all()


def test_param_groups_and_unknown_kind():
    opt = make_optimizer("adam", [{"params": _params(), "lr": 1e-3}], lr=3e-4, eps=1e-8)
    assert opt.param_groups[0]["lr"] == 1e-3
    with pytest.raises(ValueError, match="rmsprop"):
        make_optimizer("adamw", _params(), lr=1e-3, eps=1e-8)
