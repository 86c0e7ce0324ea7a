"""The command line as a package: one module per command group, one parser, one error policy."""

import argparse
import errno
import json
import signal
import subprocess
import sys

import pytest

import reciperl.cli as cli
from reciperl.cli import build_parser, common, main
from reciperl.cli import imitate as cli_imitate
from reciperl.cli import infoplane as cli_infoplane
from reciperl.cli import recipe as cli_recipe
from reciperl.cli import selfplay as cli_selfplay
from reciperl.cli import sweep as cli_sweep
from reciperl.cli import tournament as cli_tournament
from reciperl.cli import train as cli_train
from reciperl.cli import tune as cli_tune

GROUPS = [(cli_train, ["train", "resume", "eval", "play", "export"]), (cli_imitate, ["imitate", "collect"]),
          (cli_selfplay, ["selfplay"]), (cli_tournament, ["tournament", "ratings"]),
          (cli_infoplane, ["infoplane"]), (cli_recipe, ["recipe"]),
          (cli_sweep, ["sweep", "random-score"]), (cli_tune, ["tune"])]
COMMANDS = [c for _, cs in GROUPS for c in cs]


def _subcommands(p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (sub,) = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def test_commands_in_help_order():
    assert list(_subcommands(build_parser())) == COMMANDS
    assert list(_subcommands(_subcommands(build_parser())["sweep"])) == ["plan", "run", "status", "resume", "analyze"]


@pytest.mark.parametrize("module, commands", GROUPS, ids=[m.__name__ for m, _ in GROUPS])
def test_each_group_registers_its_own_commands(module, commands):
    p = argparse.ArgumentParser(prog="reciperl")
    module.add_parser(p.add_subparsers(dest="command", required=True))
    assert list(_subcommands(p)) == commands
    for name, q in _subcommands(p).items():  # every command runs a cmd_* function of its own module
        func = q.get_default("func") or _subcommands(q)["plan"].get_default("func")
        assert func.__module__ == module.__name__ and func.__name__.startswith("cmd_"), name


def test_names_of_the_single_module_still_importable():
    for module, _ in GROUPS:
        for name in dir(module):
            if name.startswith("cmd_"):
                assert getattr(cli, name) is getattr(module, name)
    assert {"cmd_train", "cmd_resume", "cmd_eval", "cmd_play", "cmd_export", "cmd_recipe", "cmd_sweep", "cmd_analyze",
            "cmd_random_score", "cmd_tune"} <= set(dir(cli))
    assert cli._summary is common.summary and cli._print_result is common.print_result
    assert cli._progress is common.progress and cli.SUMMARY_KEYS == common.SUMMARY_KEYS


def test_summary_table():
    assert common.summary("done", [("a", "1"), ("bbb", "22")]) == (
        "done\n+-----+----+\n| a   |  1 |\n| bbb | 22 |\n+-----+----+")
    assert common.progress(argparse.Namespace(no_progress=True)) is False


@pytest.mark.parametrize("argv", [[]] + [[c] for c in COMMANDS] + [["sweep", a] for a in ("plan", "run", "status",
                                                                                             "resume", "analyze")])
def test_every_help(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv + ["--help"])
    assert e.value.code == 0
    assert capsys.readouterr().out.startswith("usage: " + " ".join(["reciperl"] + argv))


def _raise(exc):
    def cmd(a):
        raise exc
    return cmd


@pytest.mark.parametrize("exc, code, err", [
    (ValueError("bad value"), 2, "error: bad value\n"),
    (FileNotFoundError("no such sweep"), 2, "error: no such sweep\n"),
    (OSError(errno.ENOSPC, "No space left on device", "/runs/x"), 2,
     "error: cannot write /runs/x: No space left on device (the disk is full: free space and resume the run)\n"),
    (ImportError("No module named 'onnx'"), 2,
     "error: a dependency is missing (No module named 'onnx'); install the matching extra, e.g. pip install -e '.[export]'\n"),
    (KeyboardInterrupt(), 130, "\ninterrupted\n"),  # before any run directory held a checkpoint
])
def test_top_level_errors(exc, code, err, monkeypatch, capsys):
    monkeypatch.setattr(cli_recipe, "cmd_recipe", _raise(exc))
    assert main(["recipe", "list"]) == code
    assert capsys.readouterr().err == err


def test_training_interrupted_by_a_signal(monkeypatch, capsys):
    from reciperl.learn.runner import TrainingInterrupted

    e = TrainingInterrupted(signal.SIGTERM)
    e.run_dir = "runs/demo"  # the runner names the run whose checkpoint it wrote
    monkeypatch.setattr(cli_train, "cmd_eval", _raise(e))
    assert main(["eval", "some-run"]) == 128 + signal.SIGTERM
    assert capsys.readouterr().err == ("\ntraining stopped by SIGTERM: the last completed iteration was saved; "
                                       "continue with `reciperl resume runs/demo`\n")


def test_recipe_errors_are_one_line(capsys):
    assert main(["recipe", "show"]) == 2
    assert capsys.readouterr().err == "error: usage: reciperl recipe show NAME [--set k=v ...] [--yaml]\n"


def test_start_up_imports_only_the_standard_library():
    """Commands import what they need when they run: the package adds only itself and stdlib modules."""
    code = ("import json, sys; import reciperl; before = set(sys.modules); import reciperl.cli; "
            "print(json.dumps(sorted(set(sys.modules) - before)))")
    new = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    assert {"reciperl.cli", "reciperl.cli.common", "reciperl.cli.train", "reciperl.cli.recipe", "reciperl.cli.sweep",
            "reciperl.cli.tune"} <= set(new)
    others = [m for m in new if not m.startswith("reciperl.cli") and m.split(".")[0] not in sys.stdlib_module_names]
    assert not others, others


@pytest.mark.parametrize("module", ["reciperl", pytest.param("reciperl.cli", marks=pytest.mark.slow)])
def test_python_dash_m(module):
    p = subprocess.run([sys.executable, "-m", module, "recipe", "diff", "ppo", "ppo"], capture_output=True, text=True)
    assert p.returncode == 0 and p.stdout == "ppo and ppo are identical\n", p.stderr


def test_version(capsys):
    from reciperl import __version__
    from reciperl.cli import main

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out == f"reciperl {__version__}\n"
