"""``reciperl --help`` and ``reciperl recipe list`` start without torch (they used to take ~2-3 s to import it).

Each check runs in a fresh interpreter: this test process has torch imported already.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})


def test_building_the_parser_and_help_import_no_torch():
    r = _run("import sys\nfrom reciperl.cli import build_parser\np = build_parser()\n"
             "assert 'torch' not in sys.modules, 'torch imported by build_parser'\n"
             "try:\n    p.parse_args(['--help'])\nexcept SystemExit:\n    pass\n"
             "print('torch' in sys.modules)")
    assert r.returncode == 0, r.stderr
    assert "train" in r.stdout and r.stdout.strip().endswith("False")


def test_recipe_list_imports_no_torch_and_lists_every_preset():
    r = _run("import sys\nfrom reciperl.cli import main\nrc = main(['recipe', 'list'])\nprint(rc, 'torch' in sys.modules)")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[-1] == "0 False"
    names = [ln.split()[0] for ln in lines[:-1]]
    assert "ppo" in names and "trpo" in names and names == sorted(names)


def test_import_reciperl_registers_the_gym_ids_without_torch():
    r = _run("import sys, gymnasium as gym, reciperl\nprint('reciperl/CartPole-v1' in gym.registry, 'torch' in sys.modules)")
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["True", "False"]


def test_the_lazy_names_are_the_real_ones():
    import reciperl
    import reciperl.api
    import reciperl.policies
    import reciperl.recipe
    import reciperl.recipe.registry

    assert reciperl.train is reciperl.api.train and reciperl.load is reciperl.policies.load
    assert reciperl.recipe.load_recipe is reciperl.recipe.registry.load_recipe
    assert set(reciperl.__all__) <= set(dir(reciperl))


def test_the_evaluate_subpackage_does_not_hide_the_evaluate_function(monkeypatch):
    import sys

    import reciperl
    import reciperl.api
    import reciperl.evaluate.evaluation  # noqa: F401  (the subpackage is loaded)

    monkeypatch.delitem(vars(reciperl), "evaluate", raising=False)  # as before the first use of the name
    setattr(reciperl, "evaluate", sys.modules["reciperl.evaluate"])  # what importing the subpackage does
    assert reciperl.evaluate is reciperl.api.evaluate
