"""The Information Plane recorder: training unchanged, one row per epoch, the library's numbers."""

from __future__ import annotations

import csv
import math
import random

import numpy as np
import pytest
import torch

from reciperl.analysis import mi_mixed, mi_pairs
from reciperl.analysis.recorder import (
    InformationPlaneRecorder,
    _Measure,
    information_pairs,
    ksg_ceiling_bits,
)
from reciperl.analysis.test_stage import TestStage, TestStageRecorder
from reciperl.learn.runner import Trainer
from reciperl.recipe.registry import load_recipe

#: infoplane-ppo, small: 2 updates x 2 epochs x 4 minibatches of 64
SMALL = ["rollout.steps_per_env=256", "update.epochs=2", "train.total_steps=512"]


def _read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _train(callbacks=(), overrides=SMALL, env="reciperl/CartPole-v1"):
    r = load_recipe("infoplane-ppo", overrides)
    t = Trainer(r, env, seed=3, callbacks=list(callbacks))
    t.learn()
    return t


def test_final_weights_are_bit_identical_with_the_recorder_and_test_stage(tmp_path):
    tiny = ["rollout.steps_per_env=128", "update.epochs=2", "train.total_steps=256"]
    plain = _train(overrides=tiny)
    state_plain = (torch.get_rng_state(), np.random.get_state()[1].copy(), random.getstate())
    ts = TestStageRecorder(TestStage("CartPole-v1", episodes=5))
    rec = InformationPlaneRecorder(test_stage=ts, probe=64, path=tmp_path / "infoplane.csv")
    recorded = _train([ts, rec], overrides=tiny)
    for k, v in plain.model.state_dict().items():
        assert torch.equal(v, recorded.model.state_dict()[k]), k
    for k, v in plain.learner.state.optimizer.state_dict()["state"][0].items():
        assert torch.equal(torch.as_tensor(v), torch.as_tensor(recorded.learner.state.optimizer.state_dict()["state"][0][k])), k
    assert torch.equal(torch.get_rng_state(), state_plain[0]) and np.array_equal(np.random.get_state()[1], state_plain[1])
    assert random.getstate() == state_plain[2]
    assert rec.steps_measured == 2 * 2 * 2 and len(rec.rows) == 4


def test_one_row_per_epoch_with_n_k_ceiling_and_every_pair(tmp_path):
    ts = TestStageRecorder(TestStage("CartPole-v1", episodes=5))
    rec = InformationPlaneRecorder(test_stage=ts, probe=128, path=tmp_path / "infoplane.csv")
    t = _train([ts, rec])
    rows = _read(tmp_path / "infoplane.csv")
    assert len(rows) == len(rec.rows) == 4
    assert [(int(r["iteration"]), int(r["epoch"]), int(r["global_epoch"])) for r in rows] == [(0, 0, 0), (0, 1, 1), (1, 0, 2), (1, 1, 3)]
    assert [int(r["global_step"]) for r in rows] == [256, 256, 512, 512]
    pairs = information_pairs(2)
    assert len(pairs) == 9 and ("X", "Y") in pairs and ("h2", "Yhat") in pairs and ("h1", "X") not in pairs
    for r in rec.rows:
        # the default: the paper's estimator, KSG on raw values for every pair, the label included
        assert r["N"] == 64 and r["k"] == 3 and r["optimizer_steps"] == 4 and r["label_estimator"] == "ksg"
        assert r["estimator_name"] == "ksg" and r["zscore"] == 0
        assert r["ceiling"] == pytest.approx(4.1765, abs=1e-4) == ksg_ceiling_bits(64, 3)
        assert math.isnan(r["label_ceiling"])  # no Ross estimator, no label ceiling
        for a, b in pairs:
            v = r[f"mi_{a}_{b}"]
            assert math.isfinite(v) and v <= r["ceiling"] + 1e-9, (a, b)
        for key in ("loss_policy", "loss_value", "entropy", "grad_norm", "grad_actor.0", "grad_critic.head",
                    "weight_actor.0", "weight_actor.1", "weight_actor.head", "weight_critic.0", "test_return"):
            assert math.isfinite(r[key]), key
    # the null: on the first minibatch of each update; the probe: at each update's last epoch
    assert [math.isfinite(r["null_hi_X_h1"]) for r in rec.rows] == [True, False, True, False]
    assert [math.isfinite(r["probe_mi_X_h1"]) for r in rec.rows] == [False, True, False, True]
    assert all(r["null_lo_X_h1"] <= r["null_hi_X_h1"] < r["mi_X_h1"] for r in rec.rows[::2])
    assert rec.rows[1]["probe_N"] == 128 and rec.rows[1]["probe_ceiling"] == pytest.approx(ksg_ceiling_bits(128, 3))
    assert rec.rows[-1]["weight_actor.0"] == pytest.approx(float(t.model.actor_trunk[0].weight.detach().abs().mean()))
    meta = rec.meta()
    assert meta["reference"] == "lqr" and {p["estimator"] for p in meta["pairs"] if p["b"] == "Y"} == {"ksg"}
    assert meta["estimator_name"] == "ksg" and "NPEET" in meta["estimator_description"] and meta["units"] == "bits"
    assert (tmp_path / "infoplane.json").exists()


def test_per_layer_gradient_norms_add_up_to_the_clipped_norm():
    # one minibatch per epoch: each row is one optimiser step
    rec = InformationPlaneRecorder(probe=None, null=0)
    _train([rec], ["rollout.steps_per_env=64", "update.epochs=2", "train.total_steps=128"])
    for r in rec.rows:
        layers = [r[c] for c in r if c.startswith("grad_actor.") or c.startswith("grad_critic.")]
        assert len(layers) == 6 and r["grad_norm"] == pytest.approx(math.sqrt(sum(x * x for x in layers)), rel=1e-5)


def test_batched_estimates_equal_mi_pairs_and_mi_mixed():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(64, 4, generator=g)
    h1 = torch.tanh(x @ torch.randn(4, 32, generator=g))
    h2 = torch.tanh(h1 @ torch.randn(32, 32, generator=g) * 0.3)
    v = {"X": x, "h1": h1, "h2": h2, "Yhat": h2 @ torch.randn(32, 2, generator=g)}
    pairs = information_pairs(2)
    cont = [p for p in pairs if "Y" not in p]
    for labels in ((x[:, 2] > 0.2).long(), torch.cat([torch.zeros(63), torch.ones(1)]).long()):  # a singleton label: mi_mixed itself
        out = _Measure(pairs, "mixed", True, 3, True, 1e-10, torch.Generator().manual_seed(7))(v, labels)["values"]
        ref = mi_pairs(v, cont, zscore=True, generator=torch.Generator().manual_seed(7), warn=False)
        for p in cont:
            assert out[pairs.index(p)].item() == pytest.approx(ref[p], abs=1e-12), p
        no_noise = _Measure(pairs, "mixed", True, 3, True, 0.0, torch.Generator())(v, labels)["values"]
        for a in ("X", "h1", "h2"):
            assert no_noise[pairs.index((a, "Y"))].item() == pytest.approx(mi_mixed(v[a], labels, noise=0.0, warn=False), abs=1e-12)
    # a label with fewer than k + 1 samples (k clipped to N_l − 1), and one matrix per batch (a large probe)
    few = (x[:, 2] > 0.2).long()
    few[torch.nonzero(few == 1).squeeze(-1)[3:]] = 2  # label 1 keeps 3 samples
    import reciperl.analysis.ksg as K

    full = _Measure(pairs, "mixed", True, 3, True, 0.0, torch.Generator())(v, few)["values"]
    for a in ("X", "h1", "h2"):
        assert full[pairs.index((a, "Y"))].item() == pytest.approx(mi_mixed(v[a], few, noise=0.0, warn=False), abs=1e-12)
    batch, K.BATCH_ELEMS = K.BATCH_ELEMS, 64 * 64
    try:
        one_by_one = _Measure(pairs, "mixed", True, 3, True, 0.0, torch.Generator())(v, few)["values"]
    finally:
        K.BATCH_ELEMS = batch
    assert np.array_equal(full, one_by_one)
    # plain KSG on the label, as NPEET: the artefact (a 32-neuron layer against a binary label gives ~0)
    labels = (x[:, 2] > 0.2).long()
    vk = dict(v, Y=labels.double()[:, None])
    ksg = _Measure(pairs, "ksg", True, 3, True, 1e-10, torch.Generator())(vk, labels)["values"]
    assert math.isfinite(ksg[pairs.index(("h1", "Y"))].item())
    assert ksg[pairs.index(("h1", "Y"))].item() != pytest.approx(mi_mixed(h1, labels, warn=False), abs=1e-3)
    # one label only: no information
    one = _Measure(pairs, "mixed", True, 3, True, 1e-10, torch.Generator())(v, torch.zeros(64, dtype=torch.long))
    assert one["values"][pairs.index(("h1", "Y"))].item() == 0.0 and one["label_ceiling"] == 0.0


def test_ksg_and_binning_estimators_and_zscore():
    ksg = InformationPlaneRecorder(estimator="ksg", probe=None, null=0)
    binning = InformationPlaneRecorder(estimator="binning", probe=None)
    zs = InformationPlaneRecorder(estimator="mixed", zscore=True, probe=None, null=0)
    _train([ksg, binning, zs], ["rollout.steps_per_env=128", "update.epochs=1", "train.total_steps=128"])
    assert ksg.rows[0]["label_estimator"] == "ksg" and math.isfinite(ksg.rows[0]["mi_h1_Y"])
    b = binning.rows[0]
    assert b["estimator"] == "binning" and b["ceiling"] == 6.0 and b["k"] == 3 and b["estimator_name"] == "binning"
    assert b["mi_X_h1"] <= 6.0 + 1e-9 and 1 <= b["patterns_h1"] <= 64 and b["mi_X_h1"] >= b["mi_h1_h2"] - 1e-9
    z = zs.rows[0]
    assert z["zscore"] == 1 and z["estimator_name"] == "mixed-z" and z["label_estimator"] == "mixed"
    assert z["mi_X_h1"] != ksg.rows[0]["mi_X_h1"] and 0.5 < z["label_ceiling"] < 1.1  # about H(Y) of the LQR label


def test_compared_estimators_run_on_the_same_minibatches():
    tiny = ["rollout.steps_per_env=128", "update.epochs=2", "train.total_steps=256"]
    alone = InformationPlaneRecorder(probe=64, null=4, seed=1)
    zs = InformationPlaneRecorder(estimator="mixed", zscore=True, probe=64, null=4, seed=1)
    both = InformationPlaneRecorder(probe=64, null=4, seed=1, compare=["mixed-z", "binning"])
    _train([alone, zs, both], tiny)
    assert len(both.rows) == len(alone.rows) == 4
    for ra, rz, rb in zip(alone.rows, zs.rows, both.rows):
        for a, b in information_pairs(2):
            key = f"{a}_{b}"
            for col in (f"mi_{key}", f"null_hi_{key}", f"probe_mi_{key}"):  # the primary: unchanged by the others
                assert rb[col] == ra[col] or (math.isnan(rb[col]) and math.isnan(ra[col])), col
            # the compared setting: the numbers of that estimator alone (its noise differs, not its counts)
            assert rb[f"mixed_z_mi_{key}"] == pytest.approx(rz[f"mi_{key}"], abs=1e-9), key
            assert math.isfinite(rb[f"binning_mi_{key}"])
        assert rb["mixed_z_estimator_name"] == "mixed-z" and rb["mixed_z_label_ceiling"] == pytest.approx(rz["label_ceiling"])
    meta = both.meta()
    assert [c["name"] for c in meta["compare"]] == ["mixed-z", "binning"]
    assert meta["compare"][0]["column_prefix"] == "mixed_z_" and meta["compare"][0]["label_estimator"] == "mixed"
    with pytest.raises(ValueError, match="estimator must be one of"):
        InformationPlaneRecorder(compare=["npeet"])
    with pytest.raises(ValueError, match="repeats"):
        InformationPlaneRecorder(compare=["ksg"])


def test_without_a_reference_the_label_pairs_are_skipped_and_the_critic_is_optional():
    rec = InformationPlaneRecorder(reference=None, critic=True, probe=None, null=4)
    _train([rec], ["rollout.steps_per_env=128", "update.epochs=1", "train.total_steps=128"])
    r = rec.rows[0]
    assert not any(c.endswith("_Y") for c in r) and r["label_estimator"] == ""
    for col in ("mi_X_c1", "mi_c1_c2", "mi_c2_V", "mi_X_V"):
        assert math.isfinite(r[col]), col


def test_a_continuous_action_env_has_no_label_and_a_log_std_gradient():
    rec = InformationPlaneRecorder(probe=16, null=0)
    _train([rec], ["rollout.steps_per_env=128", "update.epochs=1", "train.total_steps=128"], env="Pendulum-v1")
    r = rec.rows[0]
    assert rec.reference is None and "mi_h2_Y" not in r and math.isfinite(r["mi_h2_Yhat"])
    assert math.isfinite(r["grad_actor.log_std"]) and math.isfinite(r["probe_mi_X_h1"]) and r["probe_N"] == 16


def test_rejects_unknown_estimators():
    with pytest.raises(ValueError, match="estimator"):
        InformationPlaneRecorder(estimator="npeet")


def test_an_env_factory_draws_the_probe_from_the_first_rollout():
    from reciperl.envs.native.cartpole import BatchedCartPole

    def cartpoles(n):
        return BatchedCartPole(n)

    rec = InformationPlaneRecorder(probe=32, null=0)
    _train([rec], ["rollout.steps_per_env=128", "update.epochs=1", "train.total_steps=128"], env=cartpoles)
    assert rec.reference is None and rec.probe.shape == (32, 4)  # "auto" finds no CartPole id: no labels
    assert math.isfinite(rec.rows[0]["probe_mi_X_h1"]) and rec.rows[0]["probe_N"] == 32


def test_a_separate_value_optimiser_and_a_natural_gradient_step():
    rec = InformationPlaneRecorder(probe=None, null=0)
    _train([rec], ["rollout.steps_per_env=128", "update.epochs=2", "train.total_steps=128", "value.optimizer=separate",
                   "value.epochs=2", "value.minibatches=2"])
    assert len(rec.rows) == 2 and math.isfinite(rec.rows[-1]["loss_value"]) and math.isfinite(rec.rows[-1]["grad_critic.0"])
    assert math.isnan(rec.rows[0]["loss_value"])  # the value steps come after the last policy epoch
    nat = InformationPlaneRecorder(probe=None, null=0)
    _train([nat], ["rollout.steps_per_env=128", "train.total_steps=256", "trust_region.kind=trpo", "objective.kind=iwpg",
                   "value.optimizer=separate"])
    assert len(nat.rows) == 2 and nat.rows[0]["optimizer_steps"] == 1 and nat.rows[0]["N"] == 128
    assert math.isfinite(nat.rows[0]["mi_X_h1"]) and math.isfinite(nat.rows[0]["loss_value"])
