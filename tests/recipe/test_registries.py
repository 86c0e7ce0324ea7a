"""Each ingredient axis has one registry, and the recipe's choices are that registry's names."""

import pytest

from reciperl.estimators import ESTIMATORS
from reciperl.estimators.truncation import TRUNCATION_KINDS, TRUNCATIONS
from reciperl.nn.encoders import CNN_IMPLS
from reciperl.nn.init import INITS
from reciperl.nn.mlp import ACTIVATIONS
from reciperl.objectives.policy import SURROGATES
from reciperl.objectives.value import VALUE_LOSS_FNS, VALUE_LOSSES
from reciperl.optim.factory import OPTIMIZERS
from reciperl.optim.grad_clip import GRAD_CLIP_SCOPES
from reciperl.optim.schedules import KL_ADAPTIVE_VARIANTS, LR_SCHEDULES
from reciperl.recipe.config import Recipe, leaves
from reciperl.trust_region import KL_ESTIMATORS, TRUST_REGIONS
from reciperl.trust_region.early_stop import EARLY_STOP_SCOPES

AXES = {
    "objective.kind": tuple(SURROGATES),
    "trust_region.kind": TRUST_REGIONS,
    "trust_region.scope": EARLY_STOP_SCOPES,
    "trust_region.kl_estimator": KL_ESTIMATORS,
    "advantage.kind": tuple(ESTIMATORS),
    "advantage.truncation": TRUNCATION_KINDS,
    "value.loss": VALUE_LOSSES,
    "code_level.grad_clip_scope": GRAD_CLIP_SCOPES,
    "lr.schedule": LR_SCHEDULES,
    "lr.kl_variant": KL_ADAPTIVE_VARIANTS,
    "optimizer.kind": OPTIMIZERS,
    "network.activation": tuple(ACTIVATIONS),
    "network.cnn_activation": tuple(ACTIVATIONS),
    "network.cnn_impl": CNN_IMPLS,
    "network.init": INITS,
}


@pytest.mark.parametrize("key", sorted(AXES))
def test_recipe_choices_are_the_registry(key):
    _, f = leaves(Recipe())[key]
    assert tuple(f.metadata["choices"]) == tuple(AXES[key])


@pytest.mark.parametrize("key, registry", [("objective.kind", SURROGATES), ("advantage.kind", ESTIMATORS),
                                           ("trust_region.kind", TRUST_REGIONS), ("value.loss", VALUE_LOSS_FNS),
                                           ("advantage.truncation", TRUNCATIONS),
                                           ("lr.schedule", LR_SCHEDULES), ("optimizer.kind", OPTIMIZERS)])
def test_dict_registries_are_the_choices_themselves(key, registry):
    # not a copy: a name registered after import is a valid recipe value
    assert leaves(Recipe())[key][1].metadata["choices"] is registry


def test_every_registered_objective_trains_a_step():
    from reciperl.learn.runner import Trainer
    from reciperl.recipe import load_recipe

    for kind in SURROGATES:
        extra = ["update.epochs=1"] if kind == "vanilla" else []
        r = load_recipe("ppo", [f"objective.kind={kind}", "rollout.num_envs=2", "rollout.steps_per_env=16",
                                "update.minibatches=2", "train.total_steps=32"] + extra)
        t = Trainer(r, "reciperl/CartPole-v1")
        stats = t.iterate()
        assert stats["losses/policy"] == stats["losses/policy"], kind  # finite, not NaN
