"""DAgger's β schedules (Ross, Gordon & Bagnell 2011)."""

import pytest

from reciperl.imitation.beta import beta_schedule, round_beta
from reciperl.recipe import load_recipe


def test_schedules_by_hand():
    assert [beta_schedule("first", i) for i in range(4)] == [1.0, 0.0, 0.0, 0.0]
    assert [beta_schedule("linear", i, rounds=4) for i in range(6)] == [1.0, 0.75, 0.5, 0.25, 0.0, 0.0]
    assert [beta_schedule("exponential", i, p=0.5) for i in range(4)] == [1.0, 0.5, 0.25, 0.125]
    assert [beta_schedule("constant", i, value=0.3) for i in range(3)] == [1.0, 0.3, 0.3]
    with pytest.raises(ValueError, match="first, linear"):
        beta_schedule("cosine", 1)


def test_distillation_has_no_expert_round():
    r = load_recipe("distill")
    assert [round_beta(r.imitation, i) for i in range(3)] == [0.0, 0.0, 0.0]
    assert round_beta(load_recipe("dagger").imitation, 0) == 1.0


def test_a_regression_loss_with_sampled_learner_actions_is_refused():
    from reciperl.recipe.overrides import RecipeError

    with pytest.raises(RecipeError, match="imitation.learner_actions=deterministic"):
        load_recipe("dagger", ["imitation.loss=mse"])
    load_recipe("dagger", ["imitation.loss=mse", "imitation.learner_actions=deterministic"])
    load_recipe("bc", ["imitation.loss=mse"])  # BC never lets the learner act
