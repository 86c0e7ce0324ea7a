"""The `imitation` library's BC and SimpleDAggerTrainer on CartPole-v1 from the LQR expert, for a side-by-side
with ``benchmarks/imitation_budgets.py`` (same budgets, seeds, evaluation protocol).

`imitation` 1.0.1 pins gymnasium ~= 0.29 and stable-baselines3 ~= 2.2, which conflict with reciperl's
gymnasium >= 1.0, so it cannot be a reciperl extra: run this script in a venv of its own::

    python -m venv /tmp/imvenv && /tmp/imvenv/bin/pip install torch==2.13.0 imitation==1.0.1
    /tmp/imvenv/bin/python benchmarks/imitation_library.py          # prints a table, writes benchmarks/out/imitation_library.json

It does not import reciperl: the LQR gain is computed here with scipy from the same linearisation
(``reciperl.experts.lqr``, variant ``exact``). Budgets are expert labels: BC gets the expert's first
B states (whole 500-step episodes, the last one cut), DAgger ``total_timesteps = B`` with rounds of
at least one episode and 1 step (its defaults are 3 episodes and 500 steps per round, which would
spend small budgets in round 0); it collects whole episodes, so it may label more states than the
budget (the ``labels`` it used are recorded). Each BC / DAgger fit uses the library's defaults (batch 32, Adam
lr 1e-3, an MLP 32-32 policy) for ``--epochs`` (50) epochs.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# the benchmarks folder holds a profile.py: keep it from shadowing the standard library's
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != ROOT / "benchmarks"]


def lqr_gain() -> np.ndarray:
    import scipy.linalg

    mc, mp, l, g = 1.0, 0.1, 0.5, 9.8
    mt = mc + mp
    den = l * (4 / 3 - mp / mt)
    A = np.zeros((4, 4))
    A[0, 1] = A[2, 3] = 1
    A[3, 2] = g / den
    A[1, 2] = -mp * l * A[3, 2] / mt
    B = np.zeros((4, 1))
    B[3, 0] = -1 / (mt * den)
    B[1, 0] = 1 / mt + mp * l / (mt * mt * den)
    P = scipy.linalg.solve_continuous_are(A, B, 5 * np.eye(4), np.eye(1))
    return (B.T @ P).ravel()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--budgets", type=int, nargs="+", default=[100, 200, 500, 1000, 5000])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--epochs", type=int, default=50)
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "imitation_library.json"))
    a = p.parse_args()
    import gymnasium as gym
    import torch
    from imitation.algorithms import bc
    from imitation.algorithms.dagger import SimpleDAggerTrainer
    from imitation.data import types
    from stable_baselines3.common.vec_env import DummyVecEnv

    torch.set_num_threads(1)
    K = lqr_gain()

    from stable_baselines3.common.policies import BasePolicy

    def expert(obs, state=None, episode_start=None):
        return (-(np.asarray(obs, np.float64) @ K) > 0).astype(np.int64), None

    class LQRPolicy(BasePolicy):  # SimpleDAggerTrainer wants an SB3 policy (it compares spaces)
        def __init__(self, observation_space, action_space) -> None:
            super().__init__(observation_space, action_space)
            self.k = torch.as_tensor(K, dtype=torch.float64)

        def forward(self, obs, deterministic: bool = True):  # noqa: ANN001, ANN201
            return self._predict(obs, deterministic)

        def _predict(self, observation, deterministic: bool = True):  # noqa: ANN001, ANN201
            return (-(observation.double() @ self.k) > 0).long()

    def expert_states(n: int, seed: int):
        env = gym.make("CartPole-v1")
        obs_l, act_l, next_l, done_l = [], [], [], []
        ep = 0
        while len(obs_l) < n:
            o, _ = env.reset(seed=seed * 1000 + ep)
            ep += 1
            done = False
            while not done and len(obs_l) < n:
                act = int(expert(o[None])[0][0])
                o2, _, term, trunc, _ = env.step(act)
                done = term or trunc
                obs_l.append(o), act_l.append(act), next_l.append(o2), done_l.append(done)
                o = o2
        return types.Transitions(obs=np.array(obs_l, np.float32), acts=np.array(act_l), infos=np.array([{}] * n),
                                 next_obs=np.array(next_l, np.float32), dones=np.array(done_l))

    def evaluate(policy, seed: int) -> float:
        env = gym.make("CartPole-v1")
        rets = []
        for i in range(a.eval_episodes):
            o, _ = env.reset(seed=2_000_003 + seed * 1000 + i)
            total, done = 0.0, False
            while not done:
                act, _ = policy.predict(o, deterministic=True)
                o, r, term, trunc, _ = env.step(int(act))
                total += r
                done = term or trunc
            rets.append(total)
        return float(np.mean(rets))

    rows = []
    env = gym.make("CartPole-v1")
    for budget in a.budgets:
        for seed in a.seeds:
            rng = np.random.default_rng(seed)
            torch.manual_seed(seed)
            t0 = time.perf_counter()
            trainer = bc.BC(observation_space=env.observation_space, action_space=env.action_space,
                            demonstrations=expert_states(budget, seed), rng=rng)
            trainer.train(n_epochs=a.epochs, progress_bar=False, log_interval=10**9)
            wall = time.perf_counter() - t0
            rows.append({"method": "imitation BC", "budget": budget, "seed": seed, "return": evaluate(trainer.policy, seed), "wall_s": wall})
            print(json.dumps(rows[-1]), flush=True)

            rng = np.random.default_rng(seed)
            torch.manual_seed(seed)
            venv = DummyVecEnv([lambda: gym.make("CartPole-v1")])
            venv.seed(seed)
            trainer = bc.BC(observation_space=env.observation_space, action_space=env.action_space, rng=rng)
            t0 = time.perf_counter()
            with tempfile.TemporaryDirectory() as scratch:
                dagger = SimpleDAggerTrainer(venv=venv, scratch_dir=scratch, expert_policy=LQRPolicy(env.observation_space, env.action_space),
                                             bc_trainer=trainer, rng=rng)
                dagger.train(total_timesteps=budget, rollout_round_min_episodes=1, rollout_round_min_timesteps=1,
                             bc_train_kwargs={"n_epochs": a.epochs, "progress_bar": False, "log_interval": 10**9})
                labels = sum(len(t) for t in dagger._all_demos)  # whole episodes: it may pass the budget
            wall = time.perf_counter() - t0
            rows.append({"method": "imitation SimpleDAgger", "budget": budget, "seed": seed, "return": evaluate(trainer.policy, seed),
                         "wall_s": wall, "rounds": dagger.round_num, "labels": labels})
            print(json.dumps(rows[-1]), flush=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps({"argv": sys.argv, "rows": rows}, indent=2))
    print("\n| budget | imitation BC | imitation SimpleDAgger (labels used) | wall s (BC / DAgger, mean) |\n|---|---|---|---|")
    for budget in a.budgets:
        cells, walls = [], []
        for m in ("imitation BC", "imitation SimpleDAgger"):
            rs = [r for r in rows if r["budget"] == budget and r["method"] == m]
            used = f" ({statistics.mean(r['labels'] for r in rs):.0f})" if "labels" in rs[0] else ""
            cells.append(f"{statistics.mean(r['return'] for r in rs):.1f} ± {statistics.pstdev([r['return'] for r in rs]):.1f}{used}")
            walls.append(f"{statistics.mean(r['wall_s'] for r in rs):.1f}")
        print(f"| {budget} | {cells[0]} | {cells[1]} | {' / '.join(walls)} |")


if __name__ == "__main__":
    main()
