"""The β mixture: who acts, what is labelled, when a round ends, the label budget."""

import pytest
import torch

from reciperl.envs.registry import make_vec_env
from reciperl.experts.lqr import CartPoleLQR
from reciperl.imitation.collect import collect_round

EXPERT = CartPoleLQR()


def _learner(obs):  # a deliberately different policy: always push left
    return torch.zeros(obs.shape[0], dtype=torch.int64)


def _round(beta, episodes=1, n=8, budget=None, seed=0):
    env = make_vec_env("reciperl/CartPole-v1", n)
    g = torch.Generator().manual_seed(seed)
    return collect_round(env, EXPERT, _learner, beta, episodes, g, round_index=3, seed=seed, label_budget=budget)


def test_beta_one_only_expert_actions_beta_zero_only_the_learners():
    d, st = _round(1.0)
    assert bool(d.expert_acted.all()) and st.expert_fraction == 1.0
    d, st = _round(0.0)
    assert not bool(d.expert_acted.any()) and st.expert_fraction == 0.0
    assert bool((d.learner_actions == 0).all())
    assert int(d.episode.unique().numel()) >= 8


def test_labels_are_always_the_experts_deterministic_action():
    for beta in (0.0, 0.5, 1.0):
        d, _ = _round(beta)
        assert torch.equal(d.expert_actions, EXPERT(d.obs))
        assert bool((d.round == 3).all()) and bool((d.beta == beta).all())


def test_half_mixes_within_tolerance_per_env():
    d, _ = _round(0.5, episodes=2, n=4, seed=1)
    for e in range(4):
        acted = d.expert_acted[d.env_index == e].float()
        # Bernoulli(0.5) over >= 2 whole episodes (>= 20 steps): a 4-sigma band
        assert abs(float(acted.mean()) - 0.5) < 4 * 0.5 / acted.numel() ** 0.5, (e, float(acted.mean()), acted.numel())


def test_a_round_is_at_least_the_episodes_per_env_and_episodes_are_whole():
    d, st = _round(0.0, episodes=3, n=4)
    for e in range(4):
        starts = d.episode_start[d.env_index == e]
        assert bool(starts[0])  # every env begins with a fresh episode
        assert int(starts.sum()) >= 3
    assert st.episodes >= 12
    # episode ids are unique per (env, episode) and each begins with a start flag
    for ep in d.episode.unique():
        sel = (d.episode == ep).nonzero().squeeze(-1)
        assert bool(d.episode_start[sel[0]]) and int(d.env_index[sel].unique().numel()) == 1


def test_the_label_budget_cuts_the_round_exactly():
    d, st = _round(1.0, n=8, budget=123)
    assert len(d) == 123 and st.labels == 123 and st.budget_hit


def test_collection_leaves_the_global_rng_alone_and_is_deterministic():
    before = torch.get_rng_state()
    a, _ = _round(0.5, seed=4)
    assert torch.equal(torch.get_rng_state(), before)
    b, _ = _round(0.5, seed=4)
    assert torch.equal(a.obs, b.obs) and torch.equal(a.expert_acted, b.expert_acted)


def test_needs_a_learner_below_beta_one():
    env = make_vec_env("reciperl/CartPole-v1", 2)
    with pytest.raises(ValueError, match="needs a learner"):
        collect_round(env, EXPERT, None, 0.5, 1, torch.Generator())


def test_progress_counts_the_episodes_each_env_completes(capsys):
    env = make_vec_env("reciperl/CartPole-v1", 4)
    d, st = collect_round(env, _learner, None, 1.0, 2, torch.Generator().manual_seed(0), progress="reciperl/CartPole-v1")
    lines = capsys.readouterr().err.splitlines()
    # the first update always writes (the first step: no episode done yet), the last one (8 of 8) too
    assert lines[0].startswith("[reciperl/CartPole-v1 collect] episode 0/8 (0%) | labels 4 |")
    assert lines[-1].startswith(f"[reciperl/CartPole-v1 collect] episode 8/8 (100%) | labels {len(d):,} |")
    assert st.episodes >= 8
