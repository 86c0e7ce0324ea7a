"""``reciperl imitate | collect``: imitation runs (BC, DAgger, distillation) and recorded expert datasets."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from reciperl.cli.common import progress, require_at_least, summary


def cmd_imitate(a: argparse.Namespace) -> int:
    from reciperl.experts import make_expert
    from reciperl.imitation.run import ImitationRun, finish_imitation
    from reciperl.io.rundir import create_run_dir, default_name
    from reciperl.recipe.overrides import save_yaml
    from reciperl.recipe.registry import load_recipe

    require_at_least("--seed", a.seed, 0, "Gymnasium seeds are non-negative")
    require_at_least("--eval-episodes", a.eval_episodes, 1, "leave it out to use the recipe's train.eval_episodes")
    r = load_recipe(a.recipe, a.set)
    if a.expert is None and a.dataset is None:
        raise ValueError("give --expert (and/or --dataset for behaviour cloning from a recorded dataset)")
    expert = make_expert(a.expert, runs_dir=a.runs_dir) if a.expert is not None else None
    run_dir = create_run_dir(a.name or default_name(r.name, a.env, a.seed), a.runs_dir)
    save_yaml(r, run_dir / "recipe.yaml")
    try:
        run = ImitationRun(r, a.env, expert, seed=a.seed, run_dir=run_dir, dataset=a.dataset, progress=progress(a))
    except Exception:  # refused before anything was learned: leave no empty run behind
        import shutil

        shutil.rmtree(run_dir, ignore_errors=True)
        raise
    print_imitation(finish_imitation(run, a.eval_episodes), run, "imitation finished")
    return 0


def resume_imitation(run_dir: Path, a: argparse.Namespace) -> int:
    from reciperl.imitation.run import ImitationRun, finish_imitation

    if getattr(a, "steps", None) is not None:
        raise ValueError(f"{run_dir} is an imitation run, counted in rounds, not steps: extend it with --rounds N")
    require_at_least("--eval-episodes", getattr(a, "eval_episodes", None), 1,
                     "leave it out to use the recipe's train.eval_episodes")
    from reciperl.cli.train import announce_changes, resumed_recipe
    from reciperl.envs.registry import check_env_id_from_checkpoint
    from reciperl.imitation.run import migrate_imitation_checkpoint
    from reciperl.io.checkpoint import load_checkpoint
    from reciperl.io.history import RecordResume
    from reciperl.io.rundir import checkpoint_path

    # ImitationRun.from_checkpoint makes the checkpoint's env id, and a ``module:Env`` id would import
    # code lying beside the run: refuse it before, unless the user names the env (--env)
    ck = checkpoint_path(run_dir)
    sd = migrate_imitation_checkpoint(load_checkpoint(ck))
    env = getattr(a, "env", None)
    if env is None:
        check_env_id_from_checkpoint(sd.get("env_id"), ck)
    recipe, changes = resumed_recipe(sd, getattr(a, "set", None) or [], "imitation")
    rounds = getattr(a, "rounds", None)
    record = RecordResume(run_dir)
    run = ImitationRun.from_checkpoint(run_dir, progress=progress(a), runs_dir=a.runs_dir, recipe=recipe, env=env,
                                       callbacks=[record] if changes or rounds is not None else [])
    if rounds is not None:
        before = run.cfg.rounds
        run.extend(rounds)
        changes["rounds"] = {"from": before, "to": rounds}
    announce_changes(record, run, changes)
    print_imitation(finish_imitation(run, a.eval_episodes), run, "resumed imitation finished")
    return 0


def print_imitation(res: dict, run, what: str) -> None:  # noqa: ANN001 - an ImitationRun
    ev = res["eval"]
    rows = [
        ("run", str(run.run_dir) if run.run_dir else "-"),
        ("recipe", run.recipe.name),
        ("env", run.env_id),
        ("expert", run.expert_name),
        ("rounds", f"{res['rounds']} (best: round {res['best_round']})"),
        ("expert labels", f"{res['labels']:,}"),
        ("wall time", f"{res['wall_time']:.1f} s"),
        ("eval return", f"{ev['mean_return']:.1f} ± {ev['std_return']:.1f} ({ev['episodes']} det. episodes)"),
    ]
    if run.run_dir:
        rows.append(("curve", str(Path(run.run_dir) / "curve.png")))
    print(summary(what, rows))


def cmd_collect(a: argparse.Namespace) -> int:
    import re

    import torch

    from reciperl.experts import check_expert, make_expert
    from reciperl.imitation.collect import collect_round
    from reciperl.learn.runner import env_factory

    if a.episodes < 1 or a.envs < 1:
        raise ValueError("--episodes and --envs must be >= 1")
    expert = make_expert(a.expert, runs_dir=a.runs_dir)
    env = env_factory(a.env)(a.envs)
    dim = int(env.single_observation_space.shape[0])
    check_expert(expert, dim, env.single_action_space, a.env)
    name = getattr(expert, "name", None) or Path(a.expert).name
    if a.minari:
        from reciperl.imitation.minari_io import record_minari

        env.close()
        if a.out:
            raise ValueError("give --out (an npz dataset) or --minari (a Minari dataset id), not both")
        ds = record_minari(expert, a.env, a.episodes, a.minari, seed=a.seed, algorithm_name=name)
        print(summary("Minari dataset written", [("id", a.minari), ("path", str(ds.spec.data_path)), ("expert", name),
                                                 ("env", a.env), ("episodes", f"{ds.total_episodes}"),
                                                 ("steps", f"{ds.total_steps:,}")]))
        return 0
    g = torch.Generator().manual_seed(a.seed)
    data, st = collect_round(env, expert, None, 1.0, math.ceil(a.episodes / a.envs), g, seed=a.seed,
                             progress=a.env if progress(a) else None)
    out = Path(a.out) if a.out else Path("datasets") / f"{re.sub(r'[^A-Za-z0-9_.-]+', '_', name)}_{re.sub(r'[^A-Za-z0-9_.-]+', '_', a.env)}_s{a.seed}.npz"
    data.provenance.update({"expert": name, "env_id": a.env, "env_options": {}, "seed": a.seed, "observation_dim": dim,
                            "action_space": str(env.single_action_space), "envs": a.envs})
    path = data.save(out)
    env.close()
    print(summary("dataset written", [("path", str(path)), ("provenance", str(path.with_suffix(".json"))),
                                      ("expert", name), ("env", a.env), ("episodes", f"{st.episodes} completed"),
                                      ("labels", f"{len(data):,}"), ("mean return", f"{st.mean_return:.1f}")]))
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``imitate`` and ``collect`` on ``sub``."""
    i = sub.add_parser("imitate", help="behaviour cloning / DAgger / distillation from an expert")
    i.add_argument("recipe", help="an imitation preset (bc, dagger, distill) or a YAML file with an imitation: section")
    i.add_argument("--expert", default=None,
                   help="built-in expert (lqr, lqr-paper, hover-pd, combat-attacker, combat-defender; builtin:NAME is never "
                        "a run), or a run name / run directory / checkpoint; optional with --dataset for BC")
    i.add_argument("--env", required=True, help="env id, e.g. CartPole-v1, reciperl/CartPole-v1, Pendulum-v1")
    i.add_argument("--seed", type=int, default=0)
    i.add_argument("--name", default=None, help="run name under --runs-dir (a suffix is added if taken)")
    i.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a recipe key, e.g. imitation.label_budget=1000")
    i.add_argument("--dataset", default=None, help="BC from a recorded dataset (reciperl collect: an .npz path, or minari:ID for a local Minari dataset) "
                        "instead of collecting round 0")
    i.add_argument("--eval-episodes", type=int, default=None, help="final evaluation episodes (default: train.eval_episodes)")
    i.add_argument("--runs-dir", default="runs")
    i.add_argument("--no-progress", action="store_true")
    i.set_defaults(func=cmd_imitate)

    c = sub.add_parser("collect", help="record an expert's episodes as a labelled dataset (npz + json) or a Minari dataset")
    c.add_argument("--expert", required=True, help="as for imitate")
    c.add_argument("--env", required=True)
    c.add_argument("--episodes", type=int, required=True,
                   help="episodes to record (each of --envs envs completes ceil(N / envs); with --envs 1, exactly N)")
    c.add_argument("--envs", type=int, default=1, help="parallel envs")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--out", default=None, help="output .npz (default: datasets/<expert>_<env>_s<seed>.npz)")
    c.add_argument("--minari", default=None, metavar="ID",
                   help="write a Minari dataset NAMESPACE/NAME-vN instead (whole transitions on one env, episode k seeded "
                        "seed + k; needs the minari extra); `imitate bc --dataset minari:ID` reads it back")
    c.add_argument("--runs-dir", default="runs", help="where run names given as --expert are looked up")
    c.add_argument("--no-progress", action="store_true")
    c.set_defaults(func=cmd_collect)
