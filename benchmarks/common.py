"""Shared helpers for the benchmarks: threads, timers, SB3 evaluation, result writing.

Every benchmark runs both libraries in one process with the same torch thread count, times training
only (model construction and evaluation excluded), and evaluates both policies with the same protocol
as ``reciperl``'s :func:`reciperl.evaluate.evaluation.evaluate_policy`: deterministic actions,
``min(K, 8)`` fresh Gymnasium copies, copy ``i`` reset once with seed ``base + i`` (later episodes
continue that copy's RNG), each copy running a fixed quota of the K episodes.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import shlex
import statistics
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT_DIR = ROOT / "benchmarks" / "out"

#: evaluation seeds are ``EVAL_SEED_OFFSET + training seed + i``, the same base reciperl's
#: ``Trainer.evaluate`` uses by default, so the two libraries meet identical start states
EVAL_SEED_OFFSET = 1_000_003

SB3_MISSING = (
    "stable-baselines3 is not installed; the SB3 comparison needs it:\n"
    "    pip install -e '.[bench]'\n"
)


# ---------------------------------------------------------------------------------- environment
def require_sb3() -> Any:
    """Import stable_baselines3 or exit with a clear message (it is an optional dependency)."""
    try:
        import stable_baselines3
    except ImportError:
        sys.stderr.write(SB3_MISSING)
        raise SystemExit(2) from None
    return stable_baselines3


def set_threads(n: int) -> dict[str, int]:
    """Pin torch's intra-op threads for both libraries in this process; returns what torch reports.

    reciperl's Trainer calls ``torch.set_num_threads(recipe.train.torch_threads)`` when built, so the
    benchmarks also pass ``train.torch_threads=n`` (see :func:`reciperl_thread_override`); SB3 never
    changes the setting, so it keeps this one.
    """
    import torch

    torch.set_num_threads(n)
    try:  # only allowed before any inter-op parallel work has started
        torch.set_num_interop_threads(n)
    except RuntimeError:
        pass
    got = {"torch_num_threads": torch.get_num_threads(), "torch_interop_threads": torch.get_num_interop_threads()}
    print(f"[threads] torch intra-op {got['torch_num_threads']}, inter-op {got['torch_interop_threads']} "
          f"(requested {n}; OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')})", flush=True)
    return got


def reciperl_thread_override(n: int) -> str:
    return f"train.torch_threads={n}"


def torch_threads_now() -> int:
    import torch

    return torch.get_num_threads()


# ---------------------------------------------------------------------------------- timing
class Timer:
    """Accumulating wall-clock timer (``time.perf_counter``)."""

    def __init__(self) -> None:
        self.total = 0.0
        self.calls = 0

    @contextmanager
    def __call__(self) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.total += time.perf_counter() - t0
            self.calls += 1

    def wrap(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        """``fn`` with every call's duration added to this timer (for monkeypatching methods)."""

        def timed(*args: Any, **kwargs: Any) -> Any:
            with self():
                return fn(*args, **kwargs)

        timed.__wrapped__ = fn  # type: ignore[attr-defined]
        return timed


@contextmanager
def stopwatch() -> Iterator[dict[str, float]]:
    """``with stopwatch() as t: ...`` then ``t["s"]`` holds the elapsed seconds."""
    box = {"s": float("nan")}
    t0 = time.perf_counter()
    try:
        yield box
    finally:
        box["s"] = time.perf_counter() - t0


def median(xs: Sequence[float]) -> float:
    xs = [x for x in xs if x == x]
    return float(statistics.median(xs)) if xs else float("nan")


def load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (OSError, AttributeError):
        return None


# ---------------------------------------------------------------------------------- SB3 side
def sb3_evaluate(model: Any, env_id: str, episodes: int, seed: int) -> dict[str, Any]:
    """Deterministic evaluation of an SB3 model with reciperl's protocol (see the module docstring).

    ``min(episodes, 8)`` fresh ``gym.make(env_id)`` copies; copy ``i`` is reset with ``seed + i`` and
    afterwards auto-reset unseeded; each copy contributes a fixed quota of episodes, so short
    episodes do not crowd out long ones. Actions come from ``model.predict(obs, deterministic=True)``
    (argmax / Gaussian mean, clipped to a Box by SB3 as reciperl's adapter clips them).
    """
    import gymnasium as gym

    n = min(episodes, 8)
    envs = [gym.make(env_id) for _ in range(n)]
    quota = np.array([episodes // n + (1 if i < episodes % n else 0) for i in range(n)])
    counts = np.zeros(n, dtype=int)
    returns: list[float] = []
    lengths: list[int] = []
    ep_ret = np.zeros(n)
    ep_len = np.zeros(n, dtype=int)
    obs = []
    for i, e in enumerate(envs):
        o, _ = e.reset(seed=seed + i)
        e.action_space.seed(seed + i)
        obs.append(o)
    obs_arr = np.asarray(obs, dtype=np.float32)
    discrete = isinstance(envs[0].action_space, gym.spaces.Discrete)
    try:
        while (counts < quota).any():
            actions, _ = model.predict(obs_arr, deterministic=True)
            for i, e in enumerate(envs):
                a = int(actions[i]) if discrete else actions[i]
                o, r, te, tr, _ = e.step(a)
                ep_ret[i] += r
                ep_len[i] += 1
                if te or tr:
                    if counts[i] < quota[i]:
                        returns.append(float(ep_ret[i]))
                        lengths.append(int(ep_len[i]))
                        counts[i] += 1
                    ep_ret[i] = 0.0
                    ep_len[i] = 0
                    o, _ = e.reset()
                obs_arr[i] = o
    finally:
        for e in envs:
            e.close()
    return {
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "mean_length": float(np.mean(lengths)),
        "episodes": len(returns),
        "deterministic": True,
        "returns": returns,
    }


def sb3_hyperparameters(model: Any) -> dict[str, Any]:
    """What the SB3 model actually runs with (recorded next to the results, to check parity)."""
    pol = model.policy
    opt = pol.optimizer
    return {
        "n_envs": model.n_envs,
        "n_steps": model.n_steps,
        "batch_size": model.batch_size,
        "n_epochs": model.n_epochs,
        "gamma": model.gamma,
        "gae_lambda": model.gae_lambda,
        "clip_range": float(model.clip_range(1.0)),
        "clip_range_vf": model.clip_range_vf,
        "ent_coef": model.ent_coef,
        "vf_coef": model.vf_coef,
        "max_grad_norm": model.max_grad_norm,
        "learning_rate": float(model.lr_schedule(1.0)),
        "normalize_advantage": model.normalize_advantage,
        "target_kl": model.target_kl,
        "net_arch": repr(getattr(pol, "net_arch", None)),
        "activation_fn": getattr(pol.activation_fn, "__name__", repr(pol.activation_fn)),
        "ortho_init": getattr(pol, "ortho_init", None),
        "log_std_init": getattr(pol, "log_std_init", None),
        "optimizer": type(opt).__name__,
        "adam_eps": opt.defaults.get("eps"),
        "device": str(model.device),
    }


# ---------------------------------------------------------------------------------- reciperl side
def reciperl_trainer(recipe: str, env_id: str, steps: int, seed: int, threads: int, extra: Sequence[str] = ()) -> Any:
    """A reciperl Trainer with no run directory (nothing written, no logger) and pinned threads."""
    from reciperl.api import load_recipe
    from reciperl.learn.runner import Trainer
    from reciperl.recipe.overrides import apply_overrides

    r = load_recipe(recipe, [reciperl_thread_override(threads), "train.eval_every=0", "train.checkpoint_every=0", *extra])
    r = apply_overrides(r, {"train.total_steps": steps})
    return Trainer(r, env_id, seed=seed, run_dir=None, env_id=env_id)


def recipe_summary(trainer: Any) -> dict[str, Any]:
    from reciperl.recipe.overrides import to_dict

    return to_dict(trainer.recipe)


# ---------------------------------------------------------------------------------- metadata
def versions() -> dict[str, str]:
    out: dict[str, str] = {"python": platform.python_version()}
    for mod in ("reciperl", "torch", "numpy", "gymnasium", "stable_baselines3", "mujoco"):
        try:
            m = __import__(mod)
            out[mod] = str(getattr(m, "__version__", "?"))
        except ImportError:
            out[mod] = "not installed"
    return out


def machine() -> dict[str, Any]:
    cpu = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"platform": platform.platform(), "cpu": cpu, "cpu_count": os.cpu_count(), "load_average": load_average()}


def command_line() -> str:
    argv = [sys.argv[0]] + sys.argv[1:]
    try:
        argv[0] = str(Path(argv[0]).resolve().relative_to(ROOT))
    except ValueError:
        pass
    return "python " + " ".join(shlex.quote(a) for a in argv)


def meta(args: Any, defaults: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run metadata; ``non_default`` lists arguments that differ from the benchmark's defaults."""
    a = vars(args) if not isinstance(args, dict) else args
    nd = {k: v for k, v in a.items() if defaults is not None and k in defaults and defaults[k] != v}
    return {
        "command": command_line(),
        "date": _dt.datetime.now().isoformat(timespec="seconds"),
        "args": a,
        "non_default": nd,
        "versions": versions(),
        "machine": machine(),
    }


# ---------------------------------------------------------------------------------- output
def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if v != v:
            return "nan"
        if abs(v) >= 1000:
            return f"{v:,.0f}"
        if abs(v) >= 100:
            return f"{v:.1f}"
        return f"{v:.2f}" if abs(v) >= 1 else f"{v:.3f}"
    return str(v)


def markdown_table(rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None) -> str:
    if not rows:
        return "(no rows)\n"
    cols = list(columns or rows[0].keys())
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(c, "")) for c in cols) + " |")
    return "\n".join(lines) + "\n"


def write_results(name: str, title: str, rows: Sequence[dict[str, Any]], columns: Sequence[str],
                  info: dict[str, Any], notes: Sequence[str] = (), out_dir: str | Path | None = None,
                  extra: dict[str, Any] | None = None) -> tuple[Path, Path]:
    """Write ``<out>/<name>.json`` (everything) and ``<out>/<name>.md`` (table + notes); print the md."""
    out = Path(out_dir) if out_dir is not None else OUT_DIR
    out.mkdir(parents=True, exist_ok=True)
    md = [f"### {title}", ""]
    if info.get("non_default"):
        md += [f"**Non-default arguments {info['non_default']} -- not the benchmark protocol.**", ""]
    md += [f"Command: `{info['command']}`", ""]
    md += [markdown_table(rows, columns)]
    md += [f"- {n}" for n in notes]
    v, m = info["versions"], info["machine"]
    md += [
        f"- machine: {m['cpu']}, {m['cpu_count']} logical CPUs, load average at the end {m['load_average']}; "
        + ", ".join(f"{k} {val}" for k, val in v.items()),
        "",
    ]
    text = "\n".join(md)
    jpath, mpath = out / f"{name}.json", out / f"{name}.md"
    payload = {"name": name, "title": title, "meta": info, "rows": list(rows), **(extra or {})}
    jpath.write_text(json.dumps(payload, indent=2, default=str))
    mpath.write_text(text)
    print()
    print(text, flush=True)
    print(f"[written] {jpath.relative_to(ROOT) if jpath.is_relative_to(ROOT) else jpath}, "
          f"{mpath.relative_to(ROOT) if mpath.is_relative_to(ROOT) else mpath}", flush=True)
    return jpath, mpath


# ---------------------------------------------------------------------------------- one run each
def run_reciperl(recipe: str, env_id: str, steps: int, seed: int, threads: int, eval_episodes: int,
                 extra: Sequence[str] = ()) -> dict[str, Any]:
    """Train (timed: ``Trainer.learn`` only) then evaluate (untimed) one reciperl run (``extra``: recipe overrides)."""
    tr = reciperl_trainer(recipe, env_id, steps, seed, threads, extra)
    with stopwatch() as t:
        out = tr.learn()
    ev = tr.evaluate(eval_episodes, seed=EVAL_SEED_OFFSET + seed) if eval_episodes > 0 else None
    tr.env.close()
    return {
        "library": "reciperl", "recipe": recipe, "env": env_id, "seed": seed, "steps": int(out["global_step"]),
        "train_s": t["s"], "iterate_s": float(tr.wall_time), "sps": out["global_step"] / t["s"],
        "eval": ev, "torch_threads": torch_threads_now(), "_trainer": tr,
    }


def run_sb3(env_id: str, steps: int, seed: int, eval_episodes: int, ppo_kwargs: dict[str, Any]) -> dict[str, Any]:
    """Build SB3 PPO on a 1-env DummyVecEnv, train (timed: ``model.learn`` only), evaluate (untimed)."""
    require_sb3()
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env(env_id, n_envs=1, seed=seed)  # DummyVecEnv + Monitor, as SB3 users run it
    model = PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **ppo_kwargs)
    with stopwatch() as t:
        model.learn(total_timesteps=steps)
    ev = sb3_evaluate(model, env_id, eval_episodes, EVAL_SEED_OFFSET + seed) if eval_episodes > 0 else None
    env.close()
    return {
        "library": "sb3", "env": env_id, "seed": seed, "steps": int(model.num_timesteps), "train_s": t["s"],
        "sps": model.num_timesteps / t["s"], "eval": ev, "torch_threads": torch_threads_now(), "_model": model,
    }


def compare(env_id: str, recipe: str, ppo_kwargs: dict[str, Any], steps: int, seeds: Sequence[int], threads: int,
            eval_episodes: int, warmup: bool = True, abba: bool = False,
            extra: Sequence[str] = ()) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Both libraries per seed, alternating (reciperl s0, sb3 s0, reciperl s1, ...; ``abba`` flips odd seeds).

    A short untimed warm-up run of each library first pays one-off costs (lazy torch init, imports,
    MuJoCo model compilation) so that neither library's first timed run carries them.
    """
    runs: list[dict[str, Any]] = []
    parity: dict[str, Any] = {}
    if warmup:
        print("[warm-up] one 2048-step iteration of each library (untimed, discarded)", flush=True)
        w = run_reciperl(recipe, env_id, 2048, 10_000, threads, 0, extra)
        parity["reciperl_recipe"] = recipe_summary(w["_trainer"])
        w = run_sb3(env_id, 2048, 10_000, 0, ppo_kwargs)
        parity["sb3_hyperparameters"] = sb3_hyperparameters(w["_model"])
    for k, seed in enumerate(seeds):
        order = ["reciperl", "sb3"]
        if abba and k % 2 == 1:
            order.reverse()
        for lib in order:
            print(f"[run] {lib} {env_id} seed {seed}, {steps} steps ...", flush=True)
            if lib == "reciperl":
                r = run_reciperl(recipe, env_id, steps, seed, threads, eval_episodes, extra)
                parity["reciperl_recipe"] = recipe_summary(r["_trainer"])
            else:
                r = run_sb3(env_id, steps, seed, eval_episodes, ppo_kwargs)
                parity["sb3_hyperparameters"] = sb3_hyperparameters(r["_model"])
            r.pop("_trainer", None)
            r.pop("_model", None)
            r["load_average"] = load_average()
            ev = r["eval"] or {}
            print(f"      {r['steps']} steps in {r['train_s']:.1f} s ({r['sps']:.0f} steps/s), "
                  f"eval {ev.get('mean_return', float('nan')):.1f} +- {ev.get('std_return', float('nan')):.1f} "
                  f"over {ev.get('episodes', 0)} episodes, torch threads {r['torch_threads']}", flush=True)
            runs.append(r)
    return runs, parity


def paired_rows(runs: Sequence[dict[str, Any]], seeds: Sequence[int]) -> list[dict[str, Any]]:
    """One row per seed with both libraries side by side, then a median row."""
    rows = []
    for s in seeds:
        a = next(r for r in runs if r["seed"] == s and r["library"] == "reciperl")
        b = next(r for r in runs if r["seed"] == s and r["library"] == "sb3")
        rows.append({
            "seed": s,
            "steps": a["steps"] if a["steps"] == b["steps"] else f"{a['steps']} / {b['steps']}",
            "reciperl train s": a["train_s"], "SB3 train s": b["train_s"],
            "time ratio reciperl/SB3": a["train_s"] / b["train_s"],
            "reciperl steps/s": a["sps"], "SB3 steps/s": b["sps"],
            "SPS ratio reciperl/SB3": a["sps"] / b["sps"],
            "reciperl eval": _ev(a), "SB3 eval": _ev(b),
            "_a": a, "_b": b,
        })
    med = {
        "seed": "median",
        "steps": "",
        "reciperl train s": median([r["_a"]["train_s"] for r in rows]),
        "SB3 train s": median([r["_b"]["train_s"] for r in rows]),
        "time ratio reciperl/SB3": median([r["time ratio reciperl/SB3"] for r in rows]),
        "reciperl steps/s": median([r["_a"]["sps"] for r in rows]),
        "SB3 steps/s": median([r["_b"]["sps"] for r in rows]),
        "SPS ratio reciperl/SB3": median([r["SPS ratio reciperl/SB3"] for r in rows]),
        "reciperl eval": f"{median([_evm(r['_a']) for r in rows]):.1f}",
        "SB3 eval": f"{median([_evm(r['_b']) for r in rows]):.1f}",
    }
    for r in rows:
        r.pop("_a")
        r.pop("_b")
    return rows + [med]


def _evm(r: dict[str, Any]) -> float:
    return float(r["eval"]["mean_return"]) if r.get("eval") else float("nan")


def _ev(r: dict[str, Any]) -> str:
    e = r.get("eval")
    return f"{e['mean_return']:.1f} ± {e['std_return']:.1f}" if e else "-"
