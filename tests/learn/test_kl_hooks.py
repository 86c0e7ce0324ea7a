"""KLHooks: each KL-driven ingredient fires at its own scope and nowhere else."""

import pytest
import torch

from reciperl.envs.native.cartpole import BatchedCartPole
from reciperl.learn.kl_hooks import KLHooks
from reciperl.learn.learner import Learner
from reciperl.recipe import load_recipe


def _setup(extra):
    r = load_recipe("ppo", ["rollout.num_envs=2", "rollout.steps_per_env=16"] + extra)
    env = BatchedCartPole(2)
    le = Learner(r, env.single_observation_space, env.single_action_space, 2)
    obs = env.reset(seed=0)
    for _ in range(16):
        a = le.act(obs)
        obs, rew, te, tr, info = env.step(a)
        le.observe(rew, te, tr, info.get("final_obs"))
    le.finish_rollout(obs)
    batch = le.estimate()
    return KLHooks(le.model, batch, r, le.state), le, batch


def test_minibatch_scope_stops_before_the_step_and_sets_the_rate():
    hooks, le, batch = _setup(["trust_region.kind=early_stop", "trust_region.scope=minibatch", "trust_region.target_kl=0.01",
                               "lr.schedule=kl_adaptive", "lr.kl_variant=rsl_rl", "lr.kl_target=0.01"])
    params = le.model.dist_params(batch.obs).detach()
    lr0 = le.state.optimizer.param_groups[0]["lr"]
    assert not hooks.before_step(batch, params, torch.tensor(0.0))  # on-policy: KL exactly 0, no stop, rate kept
    assert le.state.optimizer.param_groups[0]["lr"] == lr0  # rsl_rl raises the rate only for 0 < KL < target / 2
    far = params.clone()
    far[:, 0] += 5.0  # a policy far from the behaviour one
    assert hooks.before_step(batch, far, torch.tensor(1.0))
    assert le.state.optimizer.param_groups[0]["lr"] == pytest.approx(lr0 / 1.5)
    assert not hooks.after_step() and not hooks.end_of_epoch([torch.tensor(1.0)])  # other scopes stay silent


def test_step_scope_reads_the_full_batch_after_the_step():
    hooks, le, batch = _setup(["trust_region.kind=early_stop", "trust_region.scope=step", "trust_region.target_kl=1e-6"])
    assert not hooks.after_step()  # nothing moved yet
    with torch.no_grad():
        le.model.actor_head.bias[0] += 1.0  # one logit up: the action probabilities change
    assert hooks.after_step()


def test_epoch_scope_uses_the_last_minibatch_kl_and_the_epoch_mean_for_the_rate():
    hooks, le, batch = _setup(["trust_region.kind=early_stop", "trust_region.scope=epoch", "trust_region.target_kl=0.01",
                               "lr.schedule=kl_adaptive", "lr.kl_variant=skrl", "lr.kl_target=0.01"])
    lr0 = le.state.optimizer.param_groups[0]["lr"]
    assert not hooks.end_of_epoch([torch.tensor(0.5), torch.tensor(0.001)])  # last one under the target: go on
    assert le.state.optimizer.param_groups[0]["lr"] == pytest.approx(lr0 / 1.5)  # mean 0.25 > 2 x target
    assert hooks.end_of_epoch([torch.tensor(0.02)])
    assert not hooks.end_of_epoch([])
