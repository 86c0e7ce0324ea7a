"""Experts: policies that label states for imitation (and serve as baselines and fixed opponents).

Built-in experts, by name (``reciperl imitate --expert NAME``, :func:`make_expert`):

=====================  ===================================  ==========================================
name                   env                                  what
=====================  ===================================  ==========================================
``lqr``                CartPole-v1, reciperl/CartPole-v1     LQR on the exact linearisation (:mod:`.lqr`)
``lqr-paper``          CartPole-v1, reciperl/CartPole-v1     the Information Plane paper's LQR variant
``hover-pd``           reciperl/QuadcopterHover-v0           cascaded PD position controller (:mod:`.hover`)
``combat-attacker``    the combat task, attacker's side      scripted attacker (:mod:`.combat`)
``combat-defender``    the combat task, defender's side      scripted defender (:mod:`.combat`)
``combat-defender-     the combat task, defender's side      the scripted defender at the attacker's
balanced``                                                  6 m/s² lateral limit (:mod:`.combat`)
``combat-hover``       the combat task, either side          hovers at its spawn (:mod:`.combat`)
=====================  ===================================  ==========================================

Anything else is a trained run or checkpoint, loaded with :func:`reciperl.load` (a run name under
``runs/``, a run directory or a ``.pt`` file). A built-in name can never be taken for a run by
accident: ``builtin:NAME`` always means the built-in expert, a path (``runs/lqr``, ``./lqr``,
``x.pt``) always a run, and a bare name that is both a built-in expert and an existing run is
refused with one line asking for one of those two spellings.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

from reciperl.experts.base import Expert, ExpertError, check_expert, expert_spaces

#: prefix that always selects a built-in expert
BUILTIN_PREFIX = "builtin:"


def _lqr(variant: str) -> Callable[[], Expert]:
    def make() -> Expert:
        from reciperl.experts.lqr import CartPoleLQR

        return CartPoleLQR(variant)
    return make


def _hover() -> Expert:
    from reciperl.experts.hover import hover_expert

    return hover_expert()


def _combat(name: str) -> Callable[[], Expert]:
    def make() -> Expert:
        from reciperl.experts.combat import combat_builtin

        return combat_builtin(name)
    return make


#: built-in experts: name -> (factory, one-line description); factories import lazily (env modules import experts)
BUILTIN_EXPERTS: dict[str, tuple[Callable[[], Expert], str]] = {
    "lqr": (_lqr("exact"), "CartPole LQR on Gymnasium's exact linearisation (Q = 5 I, R = 1)"),
    "lqr-paper": (_lqr("paper"), "CartPole LQR of the Information Plane paper's code (g = 10, approximate model)"),
    "hover-pd": (_hover, "PD position controller of reciperl/QuadcopterHover-v0"),
    "combat-attacker": (_combat("combat-attacker"), "scripted attacker of the combat task"),
    "combat-defender": (_combat("combat-defender"), "scripted defender of the combat task"),
    "combat-defender-balanced": (_combat("combat-defender-balanced"),
                                 "scripted defender of the combat task at the attacker's 6 m/s2 lateral limit"),
    "combat-hover": (_combat("combat-hover"), "either side of the combat task hovering at its spawn (a motionless opponent)"),
}


def builtin_expert(name: str) -> Expert:
    """The built-in expert ``name`` (see the table in the module docstring)."""
    if name not in BUILTIN_EXPERTS:
        raise ExpertError(f"unknown built-in expert {name!r}; built-in experts: {', '.join(BUILTIN_EXPERTS)}")
    return BUILTIN_EXPERTS[name][0]()


def _looks_like_path(spec: str) -> bool:
    return "/" in spec or spec.endswith(".pt") or spec.startswith(".")


def make_expert(spec: Any, runs_dir: str | Path = "runs", device: str = "cpu") -> Any:
    """An expert from a name, a run / checkpoint, or a policy object (returned as it is)."""
    if not isinstance(spec, (str, Path)):
        if not callable(spec):
            raise ExpertError(f"an expert must be a policy (obs -> actions), a built-in name or a run; got {spec!r}")
        return spec
    spec = str(spec)
    if spec.startswith(BUILTIN_PREFIX):
        return builtin_expert(spec[len(BUILTIN_PREFIX):])
    from reciperl.policies import load

    if spec in BUILTIN_EXPERTS and not _looks_like_path(spec):
        clash = [p for p in (Path(runs_dir) / spec, Path(spec)) if p.exists()]
        if clash:
            raise ExpertError(f"--expert {spec} names both the built-in expert {spec} and the run {clash[0]}; "
                              f"write {BUILTIN_PREFIX}{spec} for the built-in one or {clash[0]}/ for the run")
        return builtin_expert(spec)
    try:
        return load(spec, device=device, runs_dir=runs_dir)
    except FileNotFoundError:
        raise ExpertError(f"expert {spec!r} is neither a built-in expert ({', '.join(BUILTIN_EXPERTS)}) nor a run or "
                          f"checkpoint (looked in . and {runs_dir}/)") from None


__all__ = ["BUILTIN_EXPERTS", "BUILTIN_PREFIX", "Expert", "ExpertError", "builtin_expert", "check_expert", "expert_spaces",
           "make_expert"]
