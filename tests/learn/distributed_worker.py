"""One rank of the data-parallel checks in ``test_distributed.py``.

The test spawns two ranks with :func:`spawned` (``torch.multiprocessing``, torchrun's environment
variables); ``torchrun --standalone --nproc_per_node 2 distributed_worker.py OUT`` runs the same. On
every rank it runs (1) one scripted update (both ranks learn from their half of a fixed batch),
(2) a seeded CartPole run through :func:`reciperl.train` recording the weights after every
update, (3) the same run interrupted after two iterations and resumed from its checkpoint; each rank
saves what it saw to ``OUT/rank<r>.pt``. The test module imports :func:`scripted_update` from here
to compute the one-process reference.
"""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import torch

#: the scripted update's recipe: one minibatch (a mean over the whole batch: the ranks' mean of
#: means is the same quantity), every globally reduced statistic switched on
UPDATE_OVERRIDES = ["network.hidden=[16,16]", "rollout.steps_per_env=16", "update.epochs=3", "update.minibatches=1", "code_level.obs_norm=true",
                    "code_level.reward_scale=true", "code_level.adv_norm=batch", "code_level.value_norm=true",
                    "lr.schedule=kl_adaptive", "lr.kl_variant=rsl_rl"]
#: the CartPole run: 4 envs in all (2 per rank), 4 iterations of 2 minibatches; a KL target small enough that
#: early stopping ends some updates before their last step (the ranks must agree where)
RUN_OVERRIDES = ["network.hidden=[16,16]", "rollout.num_envs=4", "rollout.steps_per_env=32", "update.epochs=2",
                 "update.minibatches=2", "train.total_steps=512", "train.eval_episodes=1", "train.eval_every=0",
                 "code_level.reward_scale=true", "lr.lr=3e-3", "trust_region.kind=early_stop", "trust_region.target_kl=1e-4"]


#: the self-play run: IPPO on the combat game, 8 envs in all (4 per rank) x 8 steps, a chunk per
#: iteration, S-IPPO's pool drawn at half the chunk ends (pooled chunks pause one side on every rank alike)
SELFPLAY_OVERRIDES = ["network.hidden=[16,16]", "rollout.num_envs=8", "rollout.steps_per_env=8", "multiagent.chunk_steps=64",
                      "multiagent.pool_prob=0.5", "multiagent.eval_episodes=2", "update.epochs=2", "update.minibatches=2",
                      "train.total_steps=512"]


def flat_weights(learner) -> torch.Tensor:
    return torch.cat([learner.state.policy_flat.data, learner.state.value_flat.data]).clone()


def scripted_update(parallel=None) -> dict:
    """One rollout of fixed data (8 envs x 16 steps, 4-dim observations) and one update; rank r of
    ``parallel`` plays envs [4r, 4r + 4). Actions are scripted so both set-ups learn from the same batch."""
    from reciperl.learn.learner import Learner
    from reciperl.recipe.registry import load_recipe

    world, rank = (parallel.world_size, parallel.rank) if parallel is not None else (1, 0)
    N, T, D = 8, 16, 4
    g = torch.Generator().manual_seed(123)
    obs = torch.randn(T + 1, N, D, generator=g) * 3 + 1
    rew = torch.randn(T, N, generator=g)
    term = torch.rand(T, N, generator=g) < 0.1
    trunc = (torch.rand(T, N, generator=g) < 0.05) & ~term
    final = torch.randn(T, N, D, generator=g)
    actions = torch.randint(0, 2, (T, N), generator=g)
    n = N // world
    cols = slice(rank * n, (rank + 1) * n)
    torch.manual_seed(0)
    r = load_recipe("ppo", UPDATE_OVERRIDES)
    space = gym.spaces.Box(-float("inf"), float("inf"), (D,))
    lr = Learner(r, space, gym.spaces.Discrete(2), n, seed=0, parallel=parallel)
    for t in range(T):
        lr._sample = lambda o, t=t: actions[t, cols]  # the scripted actions instead of samples
        lr.act(obs[t, cols])
        lr.observe(rew[t, cols], term[t, cols], trunc[t, cols], final[t, cols])
    lr.finish_rollout(obs[T, cols])
    stats = lr.update()
    m = lr.model
    return {"weights": flat_weights(lr), "obs_mean": m.obs_norm.mean.clone(), "obs_var": m.obs_norm.var.clone(),
            "value_mean": m.value_norm.mean.clone(), "reward_var": lr.reward_scaler.rms.var.clone(),
            "kl": stats["losses/kl"], "lr": lr.state.optimizer.param_groups[0]["lr"]}


class Weights:
    """Records the flat weights after every update (a callback on every rank)."""

    def __init__(self) -> None:
        self.after: list[torch.Tensor] = []
        self.steps: list[float] = []  # optimiser steps of each update (fewer than 4: stopped early)

    def on_iteration_end(self, runner, stats) -> bool:
        self.after.append(flat_weights(runner.learner))
        self.steps.append(stats["trust_region/optimizer_steps"])
        return True


def main(out: Path) -> None:
    import reciperl
    from reciperl.io.rundir import checkpoint_path, create_run_dir
    from reciperl.learn import distributed
    from reciperl.learn.callbacks import Callback
    from reciperl.learn.runner import Trainer
    from reciperl.recipe.registry import load_recipe

    torch.set_num_threads(1)
    ctx = distributed.context()
    res: dict = {"world_size": ctx.world_size, "rank": ctx.rank, "update": scripted_update(ctx)}

    class Rec(Weights, Callback):
        pass

    rec = Rec()
    run = reciperl.train("ppo", env="CartPole-v1", seed=3, overrides=RUN_OVERRIDES, runs_dir=out / "runs", name="a",
                         callbacks=[rec])
    res["run_dir"] = None if run.run_dir is None else str(run.run_dir)
    res["after"] = rec.after
    res["optimizer_steps"] = rec.steps
    res["generator"] = run.trainer.learner.generator.get_state()
    res["eval"] = run.eval["mean_return"]

    # the same run, interrupted after two iterations and resumed from rank 0's checkpoint
    r = load_recipe("ppo", RUN_OVERRIDES)
    b = out / "runs" / "b"
    if ctx.is_main:
        create_run_dir("b", out / "runs")
    torch.distributed.barrier()
    first = Trainer(r, "CartPole-v1", seed=3, run_dir=b)
    first.learn(stop_after_iterations=2)
    first.env.close()
    torch.distributed.barrier()  # rank 0's checkpoint is on disk
    resumed = Trainer.from_checkpoint(checkpoint_path(b), run_dir=b)
    resumed.learn()
    res["resumed"] = flat_weights(resumed.learner)
    res["resumed_generator"] = resumed.learner.generator.get_state()
    res["resumed_steps"] = resumed.global_step
    res.update(selfplay_runs(ctx, out))
    torch.save(res, out / f"rank{ctx.rank}.pt")
    distributed.shutdown()


def selfplay_runs(ctx, out: Path) -> dict:
    """A self-play run on two ranks (weights of both sides after every iteration), then the same run
    interrupted after three iterations and resumed from rank 0's checkpoint."""
    from reciperl.io.rundir import create_run_dir
    from reciperl.learn.callbacks import Callback
    from reciperl.recipe.registry import load_recipe
    from reciperl.selfplay.runner import SelfPlayRunner, selfplay

    class Sides(Callback):
        def __init__(self) -> None:
            self.after: list[dict[str, torch.Tensor]] = []

        def on_iteration_end(self, runner, stats) -> bool:
            self.after.append({s: flat_weights(lr) for s, lr in runner.learners.items()})
            return True

    rec = Sides()
    res = selfplay("ippo", seed=5, overrides=SELFPLAY_OVERRIDES, runs_dir=out / "runs", name="sp", callbacks=[rec])
    out_sp = {"sp_after": rec.after, "sp_run_dir": None if res.run_dir is None else str(res.run_dir), "sp_eval": res.eval,
              "sp_steps": res.steps}
    r = load_recipe("ippo", SELFPLAY_OVERRIDES)
    b = out / "runs" / "spb"
    if ctx.is_main:
        create_run_dir("spb", out / "runs")
    torch.distributed.barrier()
    first = SelfPlayRunner(r, seed=5, run_dir=b)
    first.learn(stop_after_iterations=3)
    first.close()
    torch.distributed.barrier()  # rank 0's checkpoint is on disk
    resumed = SelfPlayRunner.from_checkpoint(b)
    resumed.learn()
    out_sp["sp_resumed"] = {s: flat_weights(lr) for s, lr in resumed.learners.items()}
    out_sp["sp_resumed_generators"] = {s: lr.generator.get_state() for s, lr in resumed.learners.items()}
    out_sp["sp_generators"] = {s: lr.generator.get_state() for s, lr in res.runner.learners.items()}
    resumed.close()
    return out_sp


def spawned(rank: int, world: int, port: int, out: str) -> None:
    """``torch.multiprocessing.spawn``'s entry: torchrun's environment variables, then :func:`main`."""
    import os

    os.environ.update(WORLD_SIZE=str(world), RANK=str(rank), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    main(Path(out))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
