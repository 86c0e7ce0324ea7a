"""``reciperl recipe list | show NAME | diff A B``."""

from __future__ import annotations

import argparse


def cmd_recipe(a: argparse.Namespace) -> int:
    if a.action == "list":  # from the YAML files alone: listing the presets imports no torch
        from reciperl.recipe.catalog import preset_description, preset_names

        for n in preset_names():
            print(f"{n:<24} {preset_description(n)}")
        return 0
    from reciperl.recipe import diff, load_recipe, to_yaml
    from reciperl.recipe.config import leaves

    if a.action == "show":
        if not a.names:
            raise ValueError("usage: reciperl recipe show NAME [--set k=v ...] [--yaml]")
        r = load_recipe(a.names[0], a.set)
        if a.yaml:
            print(to_yaml(r), end="")
        else:
            print(f"{r.name}: {r.description}")
            for k, (v, f) in leaves(r).items():
                if k in ("name", "description"):
                    continue
                choices = f.metadata.get("choices")
                extra = f"  [{'|'.join(choices)}]" if choices else ""
                vs = ",".join(map(str, v)) if isinstance(v, tuple) else str(v)
                print(f"  {k:<30} {vs:<14} {f.metadata.get('doc', '')}{extra}")
    elif a.action == "diff":
        if len(a.names) != 2:
            raise ValueError("usage: reciperl recipe diff A B")
        ra, rb = load_recipe(a.names[0]), load_recipe(a.names[1])
        d = diff(ra, rb)
        if not d:
            print(f"{a.names[0]} and {a.names[1]} are identical")
        w = max([len(k) for k, _, _ in d] + [3])
        for k, va, vb in d:
            print(f"  {k:<{w}}  {va!s:>16}  ->  {vb!s}")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``recipe`` on ``sub``."""
    rc = sub.add_parser("recipe", help="list | show NAME | diff A B")
    rc.add_argument("action", choices=("list", "show", "diff"))
    rc.add_argument("names", nargs="*")
    rc.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    rc.add_argument("--yaml", action="store_true", help="show as YAML")
    rc.set_defaults(func=cmd_recipe)
