"""``reciperl train | resume | eval | play | export``: one run, from training to its exported policy."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from reciperl.cli.common import print_result, progress, reports


def cmd_train(a: argparse.Namespace) -> int:
    from reciperl.api import train

    res = train(a.recipe, env=a.env, steps=a.steps, seed=a.seed, name=a.name, overrides=a.set,
                runs_dir=a.runs_dir, progress=progress(a), eval_episodes=a.eval_episodes, expert=a.expert)
    if not reports(res):
        return 0  # a data-parallel run: rank 0 reports
    if res.kind == "selfplay":  # a multi-agent env: the self-play summary, one yardstick per side
        from reciperl.cli.selfplay import print_selfplay

        print_selfplay(res, "self-play finished")
    elif res.kind == "imitation":
        from reciperl.cli.imitate import print_imitation

        print_imitation({**res.info, "eval": res.eval, "wall_time": res.wall_time}, res.runner, "imitation finished")
    else:
        print_result(res, "training finished", asked=res.runner.recipe.train.total_steps)
    return 0


def cmd_resume(a: argparse.Namespace) -> int:
    from reciperl.api import finish
    from reciperl.io.rundir import checkpoint_path, resolve_run
    from reciperl.learn import distributed
    from reciperl.learn.runner import Trainer

    run_dir = resolve_run(a.run, a.runs_dir)
    from reciperl.io.checkpoint import load_checkpoint

    sd = load_checkpoint(checkpoint_path(run_dir))
    overrides = getattr(a, "set", None) or []
    if distributed.launched() and "imitation" in sd:
        raise distributed.DistributedError(f"{run_dir} is an imitation run, which does not run data-parallel yet; resume it "
                                           "in one process (without torchrun)")
    if "imitation" in sd:  # an imitation run continues its rounds
        from reciperl.cli.imitate import resume_imitation

        return resume_imitation(run_dir, a)
    if a.rounds is not None:
        raise ValueError(f"--rounds extends imitation runs; {run_dir} is a training run: give its new total with --steps")
    if "agents" in sd or "selfplay" in sd:  # every learner of a multi-agent (self-play) run continues
        from reciperl.cli.selfplay import resume_selfplay

        return resume_selfplay(run_dir, a)
    from reciperl.api import EVAL_EPISODES_FIX, check_count
    from reciperl.io.history import RecordResume

    check_count("--eval-episodes (eval_episodes=)", a.eval_episodes, 1, EVAL_EPISODES_FIX)  # before any work or output
    recipe, changes = resumed_recipe(sd, overrides)
    record = RecordResume(run_dir)
    from reciperl.analysis.infoplane import is_infoplane_checkpoint

    if is_infoplane_checkpoint(sd):  # `reciperl infoplane`: its recorder and test stage come back with it
        if distributed.launched():
            raise distributed.DistributedError(f"{run_dir} is an Information Plane run, which does not run data-parallel; "
                                               "resume it in one process (without torchrun)")
        return _resume_infoplane(run_dir, a, sd, recipe, changes, record)
    trainer = Trainer.from_checkpoint(checkpoint_path(run_dir), run_dir=run_dir, progress=progress(a), recipe=recipe,
                                      env=getattr(a, "env", None),
                                      callbacks=[record] if changes or a.steps is not None else [])
    if a.steps is not None and a.steps < trainer.global_step:
        raise ValueError(f"--steps {a.steps} is below the {trainer.global_step} steps already done")
    if a.steps is not None and a.steps != trainer.total_steps:
        changes["steps"] = {"from": trainer.total_steps, "to": a.steps}
    main = trainer.run_dir is not None or not distributed.launched()  # a data-parallel run: rank 0 reports
    announce_changes(record, trainer, changes, say=main)
    res = finish(trainer, a.eval_episodes, steps=a.steps)
    if main:
        print_result(res, "resumed run finished")
    return 0


def _resume_infoplane(run_dir: Any, a: argparse.Namespace, sd: dict[str, Any], recipe: Any,
                      changes: dict[str, dict[str, Any]], record: Any) -> int:
    from reciperl.analysis.infoplane import resume_infoplane
    from reciperl.cli.infoplane import print_infoplane

    done, total = int(sd["runner"]["counters"]["global_step"]), int(sd["runner"]["counters"]["total_steps"])
    if a.steps is not None and a.steps < done:
        raise ValueError(f"--steps {a.steps} is below the {done} steps already done")
    if a.steps is not None and a.steps != total:
        changes["steps"] = {"from": total, "to": a.steps}
    res = resume_infoplane(run_dir, steps=a.steps, progress=progress(a), recipe=recipe, env=getattr(a, "env", None),
                           callbacks=[record] if changes else [],
                           on_ready=lambda trainer: announce_changes(record, trainer, changes))  # once the checkpoint loaded
    env = str(((sd.get("callbacks") or {}).get("infoplane_run") or {}).get("env") or res.train_env)
    print_infoplane(res, env, "resumed information plane run finished")
    return 0


def resumed_recipe(sd: dict[str, Any], overrides: list[str], kind: str = "policy_gradient") -> tuple[Any, dict[str, dict[str, Any]]]:
    """The checkpoint's recipe with ``--set`` applied, and ``{key: {"from", "to"}}`` for each changed key.

    Raises ValueError (one line) for a key a resume of a ``kind`` run (``policy_gradient``,
    ``selfplay``, ``imitation``: :data:`reciperl.io.history.RESUMABLE`) may not change, naming it and
    the keys it may; an unknown key or a value out of range is the recipe's own error (with its did-you-mean).
    Without overrides it returns ``(None, {})``: the saved recipe is used as it is.
    """
    from reciperl.io.checkpoint import CheckpointError
    from reciperl.io.history import refusal, refused_keys
    from reciperl.recipe.overrides import apply_overrides, diff, from_saved_dict, parse_overrides

    if not overrides:
        return None, {}
    wanted = parse_overrides(overrides)
    try:
        saved = from_saved_dict(sd["recipe"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"the checkpoint holds a recipe this reciperl cannot read ({e})") from None
    new = apply_overrides(saved, wanted)  # unknown keys and bad values fail here, with the recipe's message
    bad = refused_keys(list(wanted), kind)
    if bad:
        raise ValueError(refusal(bad, kind))
    return new, {k: {"from": old, "to": val} for k, old, val in diff(saved, new)}


def announce_changes(record: Any, runner: Any, changes: dict[str, dict[str, Any]], say: bool = True) -> None:
    """Hand a resume's changes to its :class:`~reciperl.io.history.RecordResume` (written to history.json
    with the next checkpoint) and say each on stderr (``say=False``: a data-parallel rank other than 0)."""
    if changes:
        record.entry = (runner.global_step, runner.iteration, changes)
        for k, c in changes.items():
            if say:
                print(f"resuming with {k} {c['from']} -> {c['to']} from step {runner.global_step}", file=sys.stderr)


def set_threads(a: argparse.Namespace) -> None:
    """Torch intra-op threads for a command that runs a policy: ``--threads`` (default 1, as a recipe's
    ``train.torch_threads``): on a small machine, small networks and a second thread contend."""
    import torch

    from reciperl.api import check_count

    check_count("--threads", a.threads, 1, "torch needs at least one thread")
    torch.set_num_threads(a.threads)


def cmd_eval(a: argparse.Namespace) -> int:
    from reciperl.api import evaluate

    from reciperl.cli.common import summary

    set_threads(a)
    ev = evaluate(a.run, episodes=a.episodes, seed=a.seed, env=a.env, runs_dir=a.runs_dir, which=a.which)
    if a.json:
        print(json.dumps({k: v for k, v in ev.items() if k != "returns"}, indent=2))
        return 0
    rows = [("run", str(a.run) + (" (checkpoints/best.pt)" if a.which == "best" else "")),
            ("eval return", f"{ev['mean_return']:.1f} ± {ev['std_return']:.1f} ({ev['episodes']} det. episodes)"),
            ("mean length", f"{ev['mean_length']:.1f}")]
    rows += [(f"outcome {k}", f"{100 * v:.1f} %") for k, v in (ev.get("outcomes") or {}).items()]
    print(summary(f"evaluation finished ({'eval_best.json' if a.which == 'best' else 'eval.json'} written)", rows))
    return 0


def cmd_play(a: argparse.Namespace) -> int:
    from reciperl.evaluate.play import play_run
    from reciperl.io.rundir import resolve_run

    set_threads(a)
    out = play_run(resolve_run(a.run, a.runs_dir), a.gif, episodes=a.episodes, seed=a.seed, env=a.env, which=a.which)
    print(f"wrote {out['path']} ({out['frames']} frames, returns {out['returns']})")
    return 0


def cmd_export(a: argparse.Namespace) -> int:
    from reciperl.io.export import export_run
    from reciperl.io.rundir import resolve_run

    set_threads(a)
    if not (a.onnx or a.torchscript):
        raise ValueError("choose --onnx and/or --torchscript")
    for rep in export_run(resolve_run(a.run, a.runs_dir), onnx=a.onnx, torchscript=a.torchscript, out_dir=a.out,
                          which=a.which):
        print(json.dumps(rep))
    return 0


#: the help of ``--which`` (eval, play, export)
WHICH_HELP = ("the checkpoint to use: last (checkpoints/last.pt, default) or best (checkpoints/best.pt, the evaluation "
              "with the highest mean return; its files get a _best suffix)")


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``train``, ``resume``, ``eval``, ``play`` and ``export`` on ``sub``."""
    t = sub.add_parser("train", help="train a recipe on an environment")
    t.add_argument("recipe", help="preset name (reciperl recipe list) or a YAML file")
    t.add_argument("--env", required=True, help="Gymnasium id, e.g. CartPole-v1, Hopper-v5")
    t.add_argument("--steps", type=int, default=None, help="environment steps (default: the recipe's train.total_steps)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--name", default=None, help="run name under --runs-dir (a suffix is added if taken)")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a recipe key, e.g. advantage.lam=0.9")
    t.add_argument("--eval-episodes", type=int, default=None)
    t.add_argument("--expert", default=None, help="the expert of a warm-start recipe (train.learner=warm_start, e.g. "
                   "dagger-ppo): a built-in (lqr, hover-pd, ...) or a run")
    t.add_argument("--runs-dir", default="runs")
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=cmd_train)

    r = sub.add_parser("resume", help="continue a run from its last checkpoint")
    r.add_argument("run")
    r.add_argument("--steps", type=int, default=None, help="new total step budget (extends the schedules' horizon)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="change a key that may change mid-run (training runs: lr.lr, lr.final, objective.clip_eps, "
                        "code_level.entropy_coef, train.eval_every, train.eval_episodes, train.checkpoint_every, "
                        "train.checkpoint_minutes; self-play: the learner keys for every side and multiagent.eval_episodes; "
                        "imitation: lr.lr, imitation.epochs/batch_size/patience/entropy_coef/l2/label_budget); "
                        "recorded in <run>/history.json and saved with the next checkpoint")
    r.add_argument("--env", default=None,
                   help="the env to continue on, for a run trained on an env the checkpoint cannot name safely (e.g. "
                        "module:EnvId-v0); its spaces must be the run's")
    r.add_argument("--rounds", type=int, default=None,
                   help="imitation runs: new total of DAgger rounds after round 0 (continues from the run's policy)")
    r.add_argument("--eval-episodes", type=int, default=None)
    r.add_argument("--runs-dir", default="runs")
    r.add_argument("--no-progress", action="store_true")
    r.set_defaults(func=cmd_resume)

    e = sub.add_parser("eval", help="deterministic evaluation of a run; writes eval.json")
    e.add_argument("run")
    e.add_argument("--threads", type=int, default=1, help="torch threads (default 1, as training)")
    e.add_argument("--json", action="store_true", help="print the evaluation as JSON instead of the summary table")
    e.add_argument("--episodes", type=int, default=10)
    e.add_argument("--seed", type=int, default=None)
    e.add_argument("--runs-dir", default="runs")
    e.add_argument("--which", choices=("last", "best"), default="last", help=WHICH_HELP)
    e.add_argument("--env", default=None, help="env id to evaluate on instead of the run's (e.g. module:EnvId-v0)")
    e.set_defaults(func=cmd_eval)

    pl = sub.add_parser("play", help="record the deterministic policy as a GIF")
    pl.add_argument("run")
    pl.add_argument("--threads", type=int, default=1, help="torch threads (default 1, as training)")
    pl.add_argument("--gif", required=True)
    pl.add_argument("--episodes", type=int, default=1)
    pl.add_argument("--seed", type=int, default=0)
    pl.add_argument("--runs-dir", default="runs")
    pl.add_argument("--which", choices=("last", "best"), default="last", help=WHICH_HELP)
    pl.add_argument("--env", default=None, help="env id to play on instead of the run's (e.g. module:EnvId-v0)")
    pl.set_defaults(func=cmd_play)

    x = sub.add_parser("export", help="export the deterministic policy (normaliser inside) with a parity check")
    x.add_argument("run")
    x.add_argument("--threads", type=int, default=1, help="torch threads (default 1, as training)")
    x.add_argument("--onnx", action="store_true")
    x.add_argument("--torchscript", action="store_true")
    x.add_argument("--out", default=None, help="output directory (default: the run directory)")
    x.add_argument("--runs-dir", default="runs")
    x.add_argument("--which", choices=("last", "best"), default="last", help=WHICH_HELP)
    x.set_defaults(func=cmd_export)
