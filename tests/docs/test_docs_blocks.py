"""Every ```python block of README.md and docs/*.md runs, each page as one tutorial.

How it works (a small collector of our own, standard library only):

- **Pages.** README.md and every ``docs/*.md`` (found by glob: a new page is tested without touching
  this file). One test per page; a page with no Python block is not collected.
- **Blocks.** A fence opened by ```` ```python ```` (or ```` ```py ````), indented or not, up to the
  closing fence at the same indentation. Shell, YAML and output blocks use their own fence languages
  (``bash``, ``yaml``, ``text``) and are never run.
- **A page is a tutorial.** Its blocks run in order in one namespace, in a fresh temporary working
  directory (so ``runs/<name>`` written by one block is there for ``reciperl.load("<name>")`` in the
  next), with one torch thread.
- **Undefined names.** Before a block runs, every name it reads must be bound by the blocks before it,
  by the block itself, or be a builtin (:func:`undefined_names`); the test fails naming them, so a
  snippet that only works with some unseen setup (``obs`` out of nowhere) is caught even when skipped.
- **Skipping.** A block preceded by the line ``<!-- docs-test: skip (WHY) -->`` is checked for
  undefined names but not run. The reason is mandatory (the test fails without one); keep these rare.
- **Short trainings** (the :func:`short_runs` fixture). The docs train with real budgets
  (``steps=100_000``); the test keeps every call and every argument but caps the size of the run:
  ``reciperl.train`` (the same function as ``reciperl.api.train``) gets ``steps`` capped at
  :data:`STEPS_CAP` and the overrides :data:`SHORT` appended after the page's own (so they win):
  one small rollout, one DAgger round of two epochs, one-iteration self-play chunks, one evaluation
  episode. ``Runner.learn``
  caps ``total_steps`` at :data:`STEPS_CAP` for the loops the docs drive themselves, and
  Stable-Baselines3's ``learn(total_timesteps=...)`` (the comparison page) is capped the same way
  (SB3 still collects its one rollout of ``n_steps``). Nothing else is changed: the same recipes,
  envs, callbacks and names run.
- **Registries.** What a page registers (an estimator, an env id) is removed after the page
  (:func:`restore_registries`), so the rest of the suite sees the registries as shipped.
- **Slow pages.** A page in :data:`SLOW_PAGES` is marked ``slow`` (``-m slow`` runs it); the default
  suite runs all the others.
"""

from __future__ import annotations

import ast
import builtins
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import pytest

ROOT = Path(__file__).resolve().parents[2]

#: the largest env-step budget a docs training gets in the test (a few rollouts of the SHORT size)
STEPS_CAP = 128
#: overrides appended to every ``reciperl.train`` call of the docs (after the page's own, so they win)
SHORT = [
    "rollout.num_envs=4", "rollout.steps_per_env=32",     # 128 env steps per iteration: one iteration
    "train.eval_episodes=1",                              # the final deterministic evaluation
    "imitation.rounds=1", "imitation.epochs=2", "imitation.eval_episodes=1", "imitation.value_prefit=1",
    "multiagent.chunk_steps=128", "multiagent.eval_episodes=1",
]
#: pages whose blocks take more than a few seconds even when shortened: page -> why
SLOW_PAGES: dict[str, str] = {
    "docs/coming-from-sb3-cleanrl.md": "Stable-Baselines3 collects its whole 2,048-step rollout and runs 10 epochs of "
                                       "64-sample minibatches even when learn() is capped (~4 s of CPU)",
}

SKIP = re.compile(r"^\s*<!--\s*docs-test:\s*skip\b(.*?)-->\s*$")
FENCE = re.compile(r"^(\s*)```(\w*)")


@dataclass(frozen=True)
class Block:
    """One Python block of a page: its first code line (1-based), the code, and why it is skipped (or None)."""

    line: int
    code: str
    skip: str | None


def pages() -> list[Path]:
    return [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))


def python_blocks(text: str) -> list[Block]:
    """The ```python blocks of a Markdown text, dedented, with their skip markers."""
    lines = text.splitlines()
    out: list[Block] = []
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, lang = m.group(1), m.group(2)
        j = i + 1
        while j < len(lines) and not re.match(rf"^{re.escape(indent)}```\s*$", lines[j]):
            j += 1
        if lang in ("python", "py"):
            prev = next((lines[k] for k in range(i - 1, -1, -1) if lines[k].strip()), "")
            skip = SKIP.match(prev)
            code = "\n".join(ln[len(indent):] if ln.startswith(indent) else ln.lstrip() for ln in lines[i + 1:j])
            out.append(Block(i + 2, code, skip.group(1).strip(" ():") if skip else None))
        i = j + 1
    return out


def _bound(tree: ast.AST) -> set[str]:
    """Every name a block binds anywhere (assignments, imports, defs, arguments, loop and with targets)."""
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and isinstance(node.ctx, (ast.Store, ast.Del)):
            names.add(node.id)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names}
        elif isinstance(node, ast.arg):
            names.add(node.arg)
        elif isinstance(node, ast.ExceptHandler) and node.name:
            names.add(node.name)
    return names


def undefined_names(code: str, known: set[str]) -> list[str]:
    """Names ``code`` reads that neither it, ``known`` (the page so far) nor the builtins bind."""
    tree = ast.parse(code)
    bound = _bound(tree) | known | set(dir(builtins))
    read = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}
    return sorted(read - bound)


@pytest.fixture
def short_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """Cap the docs' trainings (see the module docstring): ``reciperl.train`` and ``Runner.learn``."""
    import reciperl
    import reciperl.api
    from reciperl.learn.runner import Runner

    real_train, real_learn = reciperl.api.train, Runner.learn

    def train(*args: Any, steps: int | None = None, overrides: Any = None, **kwargs: Any) -> Any:
        if isinstance(overrides, dict):
            overrides = [f"{k}={v}" for k, v in overrides.items()]
        return real_train(*args, steps=min(steps, STEPS_CAP) if steps else None,
                          overrides=list(overrides or []) + SHORT, **kwargs)

    def learn(self: Runner, total_steps: int | None = None, *args: Any, **kwargs: Any) -> Any:
        self.total_steps = min(total_steps or self.total_steps, STEPS_CAP)
        return real_learn(self, self.total_steps, *args, **kwargs)

    try:
        from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
    except ImportError:  # a page that imports SB3 then fails on its import, naming the missing package
        pass
    else:
        real_sb3_learn = OnPolicyAlgorithm.learn

        def sb3_learn(self: Any, total_timesteps: int, *args: Any, **kwargs: Any) -> Any:
            return real_sb3_learn(self, min(total_timesteps, STEPS_CAP), *args, **kwargs)

        monkeypatch.setattr(OnPolicyAlgorithm, "learn", sb3_learn)
    # reciperl.train first: the package resolves the name on first use from reciperl.api, so patching
    # reciperl.api first would make monkeypatch record (and restore) the wrapper as the package's value
    monkeypatch.setattr(reciperl, "train", train)
    monkeypatch.setattr(reciperl.api, "train", train)
    monkeypatch.setattr(Runner, "learn", learn)


@pytest.fixture
def restore_registries() -> Iterator[None]:
    """Put every registry back as it was: the pages register ingredients and envs (``register_estimator``,
    ``register_native``, ...) as a user would, and the registries are module-level dicts shared by the
    whole test process. A registry is an upper-case dict attribute of a loaded ``reciperl`` module."""
    import sys

    def registries() -> dict[int, dict]:
        out = {}
        for name, mod in list(sys.modules.items()):
            if name.split(".")[0] == "reciperl":
                for attr, value in list(vars(mod).items()):
                    if attr.isupper() and isinstance(value, dict):
                        out[id(value)] = value
        return out

    saved = {k: (d, dict(d)) for k, d in registries().items()}
    yield
    for d, copy in saved.values():
        d.clear()
        d.update(copy)


def _page_params() -> Iterator[Any]:
    for p in pages():
        blocks = python_blocks(p.read_text(encoding="utf-8"))
        if not blocks:
            continue
        rel = p.relative_to(ROOT).as_posix()
        marks = [pytest.mark.slow] if rel in SLOW_PAGES else []
        yield pytest.param(rel, blocks, id=rel, marks=marks)


@pytest.mark.parametrize(("page", "blocks"), list(_page_params()))
def test_page_blocks_run_in_order(page: str, blocks: list[Block], short_runs: None, restore_registries: None,
                                  tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, Any] = {"__name__": "__docs__"}
    for b in blocks:
        where = f"{page}:{b.line}"
        missing = undefined_names(b.code, set(namespace))
        assert not missing, f"{where}: the block reads {', '.join(missing)}, which no earlier block of the page defines"
        if b.skip is not None:
            assert b.skip, f"{where}: a skipped block says why: <!-- docs-test: skip (WHY) -->"
            namespace.update(dict.fromkeys(_bound(ast.parse(b.code))))  # what it would define, for the next blocks' check
            continue
        code = compile("\n" * (b.line - 1) + b.code, str(ROOT / page), "exec")  # tracebacks show the page's lines
        exec(code, namespace)  # noqa: S102 - the docs' own code


def test_the_collector_finds_blocks_markers_and_undefined_names():
    text = ("Intro\n\n```python\nx = 1\n```\n\n```bash\nreciperl train ppo\n```\n\n"
            "<!-- docs-test: skip (needs a GPU) -->\n```python\ny = x + obs\n```\n\n"
            "1. A list item:\n\n    ```python\n    z = [i for i in range(3)]\n    ```\n")
    blocks = python_blocks(text)
    assert [(b.line, b.code, b.skip) for b in blocks] == [(4, "x = 1", None), (13, "y = x + obs", "needs a GPU"),
                                                          (19, "z = [i for i in range(3)]", None)]
    assert undefined_names(blocks[1].code, {"x"}) == ["obs"]
    assert undefined_names("def f(a):\n    return a + b\n", set()) == ["b"]
    assert undefined_names("import numpy as np\nfor i in range(2):\n    np.zeros(i)\n", set()) == []


def test_every_docs_page_is_collected():
    names = {p.name for p in pages()}
    assert {"README.md", "python-api.md", "index.md"} <= names
    assert names >= {p.name for p in (ROOT / "docs").glob("*.md")}
