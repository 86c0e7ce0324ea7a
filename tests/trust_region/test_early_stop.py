import math

import pytest

from reciperl.trust_region import EARLY_STOP_SCOPES, KLEarlyStop


@pytest.mark.parametrize("scope", EARLY_STOP_SCOPES)
def test_fires_only_at_its_scope_and_above_limit(scope):
    es = KLEarlyStop(0.01, scope=scope, threshold=1.5)
    assert es.limit == pytest.approx(0.015)
    for at in EARLY_STOP_SCOPES:
        assert es.should_stop(0.02, at) is (at == scope)
        assert es.should_stop(0.014, at) is False
    # Strictly greater than the limit.
    assert es.should_stop(0.015, scope) is False
    assert es.should_stop(0.0150001, scope) is True


def test_default_is_sipga_esc():
    es = KLEarlyStop(0.01)
    assert (es.scope, es.threshold) == ("step", 1.0)
    assert es.should_stop(0.011, "step")
    assert not es.should_stop(0.009, "step")
    assert not es.should_stop(1.0, "minibatch")
    assert not es.should_stop(1.0, "epoch")


def test_anchor_factories():
    sb3 = KLEarlyStop.sb3(0.01)
    assert (sb3.scope, sb3.threshold) == ("minibatch", 1.5)
    assert not sb3.should_stop(0.012, "minibatch") and sb3.should_stop(0.016, "minibatch")
    clean = KLEarlyStop.cleanrl(0.02)
    assert (clean.scope, clean.threshold) == ("epoch", 1.0)
    assert clean.should_stop(0.021, "epoch") and not clean.should_stop(0.021, "minibatch")
    assert KLEarlyStop.sipga().target_kl == 0.01


def test_nan_and_inf_stop():
    es = KLEarlyStop(0.01)
    assert es.should_stop(math.nan, "step")
    assert es.should_stop(math.inf, "step")
    assert not es.should_stop(math.nan, "epoch")


@pytest.mark.parametrize("bad", [0.0, -0.01, math.nan, math.inf])
def test_invalid_target_kl(bad):
    with pytest.raises(ValueError, match="target_kl"):
        KLEarlyStop(bad)


def test_invalid_scope_and_at():
    with pytest.raises(ValueError, match="scope"):
        KLEarlyStop(0.01, scope="batch")
    with pytest.raises(ValueError, match="threshold"):
        KLEarlyStop(0.01, threshold=0.0)
    with pytest.raises(ValueError, match="at="):
        KLEarlyStop(0.01).should_stop(0.1, "iteration")
