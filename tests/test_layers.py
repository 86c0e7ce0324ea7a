"""The package's layering, read off its source with ``ast`` (nothing is imported to check it).

1. ``reciperl/envs`` imports nothing from the layers above it (:data:`ABOVE_ENVS`). Opponents are
   policy objects passed in; a string naming one (``env.opponent=RUN``) is resolved above the envs,
   by the resolver ``reciperl.selfplay.opponent_spec`` registers with
   ``reciperl.envs.options.register_option_resolver``.
2. ``reciperl/learn`` imports nothing from the layers that drive it (:data:`ABOVE_LEARN`).
3. No private name (``_name``, a module or an object) is imported across a package boundary: what two
   packages share is public and documented. An alias (``import x as _x``) is not a private name.
4. The ingredient packages (:data:`INGREDIENTS`) import nothing of reciperl but each other (they are
   the bottom layer: plain torch functions that recipes combine).

A *package* is a first-level subpackage of ``reciperl`` (``envs``, ``learn``, ``nn``, ...); a top-level
module (``policies.py``, ``api.py``) is a package of its own, and so is ``reciperl/__init__.py``
(``reciperl``). Every import statement counts, wherever it is: module level, inside functions (lazy
imports), under ``if TYPE_CHECKING:``; ``import a.b``, ``from a import b`` (``b`` a module or a name)
and relative imports (resolved against the importing module).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import reciperl

PACKAGE_DIR = Path(reciperl.__file__).resolve().parent
ROOT = PACKAGE_DIR.parent

#: rule 1: what ``reciperl/envs`` must not import (packages and top-level modules)
ABOVE_ENVS = frozenset({"learn", "selfplay", "imitation", "analysis", "experiments", "experts", "evaluate", "cli", "api",
                        "policies"})
#: rule 2: what ``reciperl/learn`` must not import
ABOVE_LEARN = frozenset({"selfplay", "imitation", "analysis", "experiments", "cli"})
#: rule 4: the bottom layer, the recipe's ingredients; they import (of reciperl) only each other
INGREDIENTS = frozenset({"objectives", "estimators", "trust_region", "optim"})

#: known violations in files this change may not touch (another rewrite is under way there):
#: (file, forbidden module or module prefix) -> why it stays for now. An entry that no longer
#: matches any import fails ``test_known_violations_are_still_there``, so it is removed once fixed.
KNOWN: dict[tuple[str, str], str] = {}


@dataclass(frozen=True)
class Imported:
    """One imported module or name: where (file, line, importing package) and what."""

    file: str  # path relative to the repository root, e.g. "reciperl/envs/drones/combat.py"
    line: int
    package: str  # the importing package ("envs", "policies", "reciperl" for reciperl/__init__.py)
    target: str  # the module the statement loads: "reciperl.selfplay.population"
    name: str | None  # the name taken from ``target`` (``from target import name``, a non-module), else None
    text: str  # the import as written (one name of it), for the messages

    @property
    def target_package(self) -> str | None:
        """The package ``target`` belongs to, or None outside reciperl."""
        return package_of(self.target) if self.target.split(".")[0] == "reciperl" else None

    def private_part(self) -> str | None:
        """The first private component of what is imported (module path after ``reciperl``, then the name)."""
        parts = self.target.split(".")[1:] + ([self.name] if self.name else [])
        return next((p for p in parts if p.startswith("_") and not (p.startswith("__") and p.endswith("__"))), None)

    def where(self) -> str:
        return f"{self.file}:{self.line}: `{self.text}`"


def package_of(module: str) -> str:
    """``reciperl.envs.drones.combat`` -> ``envs``; ``reciperl.policies`` -> ``policies``; ``reciperl`` -> ``reciperl``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


@lru_cache(maxsize=1)
def package_modules() -> dict[str, Path]:
    """Every module of the package: dotted name -> file."""
    out = {}
    for path in sorted(PACKAGE_DIR.rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def imports_of(source: str, module: str, is_package: bool, file: str, modules: frozenset[str] | set[str]) -> list[Imported]:
    """Every import of one module's ``source`` (``module`` its dotted name; ``modules`` the known module names,
    to tell ``from pkg import submodule`` from ``from module import name``)."""
    package = package_of(module)
    found: list[Imported] = []
    for node in ast.walk(ast.parse(source, file)):
        if isinstance(node, ast.Import):
            for a in node.names:
                found.append(Imported(file, node.lineno, package, a.name, None, f"import {a.name}"))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            written = "." * node.level + (node.module or "")
            for a in node.names:
                text = f"from {written} import {a.name}" + (f" (= {target})" if node.level else "")
                sub = f"{target}.{a.name}"
                if sub in modules:
                    found.append(Imported(file, node.lineno, package, sub, None, text))
                else:
                    found.append(Imported(file, node.lineno, package, target, a.name, text))
    return found


@lru_cache(maxsize=1)
def all_imports() -> tuple[Imported, ...]:
    mods = package_modules()
    names = frozenset(mods)
    out: list[Imported] = []
    for module, path in mods.items():
        rel = path.relative_to(ROOT).as_posix()
        out += imports_of(path.read_text(encoding="utf-8"), module, path.name == "__init__.py", rel, names)
    return tuple(out)


def _matches(imp: Imported, forbidden: str) -> bool:
    return imp.target == forbidden or imp.target.startswith(forbidden + ".")


def _known(imp: Imported) -> bool:
    return any(f == imp.file and _matches(imp, t) for f, t in KNOWN)


def _from_root(imp: Imported) -> bool:
    """``from reciperl import NAME`` of a non-dunder name: the root re-exports the top layers (train, load, ...)."""
    return imp.target == "reciperl" and imp.name is not None and not imp.name.startswith("__")


def envs_violations(imports: tuple[Imported, ...] | list[Imported]) -> list[str]:
    """Rule 1: env modules that import a layer above the envs."""
    bad = [i for i in imports if i.package == "envs" and (i.target_package in ABOVE_ENVS or _from_root(i)) and not _known(i)]
    return [f"{i.where()}: reciperl/envs imports {'the reciperl root' if _from_root(i) else 'reciperl.' + str(i.target_package)}, "
            "a layer above it; take the object as an argument (a Policy) or resolve it above the envs "
            "(reciperl.envs.options.register_option_resolver)" for i in bad]


def learn_violations(imports: tuple[Imported, ...] | list[Imported]) -> list[str]:
    """Rule 2: learn modules that import a layer which drives learn."""
    return [f"{i.where()}: reciperl/learn imports {i.target_package}, a layer above it; move the shared code down or "
            f"pass it in" for i in imports if i.package == "learn" and i.target_package in ABOVE_LEARN and not _known(i)]


def private_violations(imports: tuple[Imported, ...] | list[Imported]) -> list[str]:
    """Rule 3: private names imported from another package."""
    return [f"{i.where()}: the private name {i.private_part()!r} crosses from reciperl.{i.target_package} into "
            f"{i.package}; make it public and document it (or keep its use inside its package)"
            for i in imports if i.target_package is not None and i.target_package != i.package
            and i.private_part() is not None and not _known(i)]


def ingredient_violations(imports: tuple[Imported, ...] | list[Imported]) -> list[str]:
    """Rule 4: ingredient packages that import reciperl beyond the ingredients."""
    return [f"{i.where()}: the ingredient package {i.package} imports reciperl.{i.target_package}; ingredients import "
            f"only torch and each other ({', '.join(sorted(INGREDIENTS))})"
            for i in imports if i.package in INGREDIENTS and i.target_package is not None
            and i.target_package not in INGREDIENTS and not _known(i)]


def _report(problems: list[str]) -> str:
    return f"{len(problems)} layering violation(s):\n" + "\n".join(problems)


# ---------------------------------------------------------------------------------- the rules
def test_envs_import_nothing_above_them():
    problems = envs_violations(all_imports())
    assert not problems, _report(problems)


def test_learn_imports_nothing_that_drives_it():
    problems = learn_violations(all_imports())
    assert not problems, _report(problems)


def test_no_private_name_crosses_a_package():
    problems = private_violations(all_imports())
    assert not problems, _report(problems)


def test_ingredients_import_only_each_other():
    problems = ingredient_violations(all_imports())
    assert not problems, _report(problems)


def test_known_violations_are_still_there():
    stale = [f"{f} -> {t} ({why})" for (f, t), why in KNOWN.items()
             if not any(i.file == f and _matches(i, t) for i in all_imports())]
    assert not stale, "KNOWN lists violations that are gone; remove them: " + "; ".join(stale)


def test_every_module_was_read():
    mods = package_modules()
    assert {"reciperl", "reciperl.envs.drones.combat", "reciperl.policies", "reciperl.selfplay.opponent_spec"} <= set(mods)
    seen = {i.file for i in all_imports()}
    assert "reciperl/envs/drones/combat.py" in seen and "reciperl/trust_region/trpo.py" in seen


# ---------------------------------------------------------------------------------- the checker itself
_BAD = '''\
from __future__ import annotations
import reciperl.selfplay.population
from typing import TYPE_CHECKING
from reciperl import load
from reciperl.nn.mlp import _private_table
from ..drones import dynamics
if TYPE_CHECKING:
    from reciperl.policies import Policy

def lazy():
    from reciperl.learn.runner import Trainer
    from reciperl.selfplay import stacked as _stacked
    from . import _helpers
'''


def _bad_imports(module: str = "reciperl.envs.drones.combat") -> list[Imported]:
    modules = {"reciperl.selfplay.stacked", "reciperl.envs.drones.dynamics", "reciperl.envs.drones._helpers"}
    return imports_of(_BAD, module, False, "reciperl/envs/drones/combat.py", modules)


def test_the_checker_sees_every_import_form_and_names_file_line_and_import():
    problems = envs_violations(_bad_imports())
    assert len(problems) == 5, _report(problems)
    for line, what in ((2, "import reciperl.selfplay.population"), (4, "from reciperl import load"),
                       (8, "from reciperl.policies import Policy"), (11, "from reciperl.learn.runner import Trainer"),
                       (12, "from reciperl.selfplay import stacked")):
        assert any(p.startswith(f"reciperl/envs/drones/combat.py:{line}: `{what}`") for p in problems), (line, problems)
    # a relative import resolves inside the package: allowed
    rel = [i for i in _bad_imports() if i.line == 6]
    assert [i.target for i in rel] == ["reciperl.envs.drones.dynamics"]


def test_the_checker_finds_private_names_across_packages_only():
    problems = private_violations(_bad_imports())
    assert len(problems) == 1 and "combat.py:5:" in problems[0] and "_private_table" in problems[0], problems
    # the alias `as _stacked` is no private name, and `from . import _helpers` stays in envs
    inside = private_violations(_bad_imports("reciperl.nn.other"))  # now the nn import is inside its package
    assert not inside, inside


def test_the_checker_flags_learn_and_ingredient_imports():
    src = "def f():\n    from reciperl.selfplay.runner import selfplay\n    import reciperl.nn.mlp\n"
    learn = imports_of(src, "reciperl.learn.x", False, "reciperl/learn/x.py", set())
    assert len(learn_violations(learn)) == 1 and "reciperl/learn/x.py:2:" in learn_violations(learn)[0]
    ingredient = imports_of(src, "reciperl.optim.x", False, "reciperl/optim/x.py", set())
    assert [p.split(":")[1] for p in ingredient_violations(ingredient)] == ["2", "3"]
    assert not ingredient_violations(imports_of("from ..trust_region import kl\n", "reciperl.optim.x", False,
                                                "reciperl/optim/x.py", {"reciperl.trust_region.kl"}))
