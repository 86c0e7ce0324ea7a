"""Populations: the ordered list of one side's policies (chunk checkpoints, or scripted controllers).

On disk a population is a directory with ``population.json``::

    {"format": 1, "side": "defender", "env_id": "reciperl/Combat-v0",
     "members": [{"name": "defender@1000000", "step": 1000000, "path": "chunk_0001.pt"},
                 {"name": "combat-attacker", "step": 0, "builtin": "combat-attacker"}, ...]}

and one checkpoint per trained member (``path``, relative to the directory): an ordinary policy
checkpoint (format 2 of :mod:`reciperl.io.checkpoint`: recipe, env id, policy spec, the learner's
model) plus ``side`` and ``step``, so ``reciperl.load(member_path)`` rebuilds the policy. A scripted
controller joins with ``builtin`` (a name of :mod:`reciperl.experts`); any other loadable run joins
with its checkpoint's path. Members are kept in the order they were added (training order).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from reciperl.io.checkpoint import load_checkpoint, save_checkpoint, write_atomic

POPULATION_FILE = "population.json"
POPULATION_FORMAT = 1


class PopulationError(ValueError):
    """A population that cannot be used (empty, another env or side, damaged index); names the fix."""


@dataclass(frozen=True)
class Member:
    """One policy of a population."""

    name: str  #: unique within the population, e.g. ``defender@1000000``
    step: int = 0  #: env steps of training when it was saved (0 for scripted controllers)
    path: str | None = None  #: checkpoint path, relative to the population directory (or absolute)
    builtin: str | None = None  #: a built-in expert's name instead of a checkpoint


class Population:
    """One side's members, in training order (see the module docstring)."""

    def __init__(self, directory: str | Path | None, side: str, env_id: str, members: list[Member] | None = None) -> None:
        # None: a population in memory only (a self-play runner without a run directory); it takes scripted
        # members but refuses checkpoints, which need a directory to live in
        self.directory = Path(directory) if directory is not None else None
        self.side, self.env_id = side, env_id
        self.members: list[Member] = list(members or [])

    def __len__(self) -> int:
        return len(self.members)

    def __repr__(self) -> str:
        where = self.directory if self.directory is not None else "memory"
        return f"Population({self.side} of {self.env_id}: {len(self)} members in {where})"

    @property
    def names(self) -> list[str]:
        return [m.name for m in self.members]

    # ------------------------------------------------------------------ building
    def _add(self, member: Member) -> Member:
        if member.name in self.names:
            raise PopulationError(f"population {self.directory} already has a member named {member.name}")
        self.members.append(member)
        if self.directory is not None:
            self.save()
        return member

    def add_checkpoint(self, state: dict[str, Any], step: int, name: str | None = None) -> Member:
        """Write a policy checkpoint (``state`` holds recipe, env_id, policy, learner) as a new member."""
        if self.directory is None:
            raise PopulationError(f"this {self.side} population is in memory only (a self-play runner without a run "
                                  "directory); give the runner run_dir= (or Population a directory) to write checkpoints")
        name = name or f"{self.side}@{step}"
        rel = f"chunk_{len(self.members):04d}.pt"
        save_checkpoint({**state, "side": self.side, "step": int(step)}, self.directory / rel)
        return self._add(Member(name, int(step), rel))

    def add_builtin(self, expert: str) -> Member:
        """A scripted controller (a built-in expert name) as a member."""
        from reciperl.experts import BUILTIN_EXPERTS

        if expert not in BUILTIN_EXPERTS:
            raise PopulationError(f"unknown built-in expert {expert!r}; built-in experts: {', '.join(BUILTIN_EXPERTS)}")
        return self._add(Member(expert, 0, None, expert))

    def add_run(self, path: str | Path, name: str | None = None, step: int | None = None) -> Member:
        """Any trained run or checkpoint file as a member (its path is stored as given, resolved)."""
        from reciperl.io.rundir import checkpoint_path

        p = Path(path)
        p = checkpoint_path(p) if p.is_dir() else p
        sd = load_checkpoint(p)
        return self._add(Member(name or p.parent.parent.name if p.name == "last.pt" else name or p.stem,
                                int(step if step is not None else sd.get("step", 0)), str(p.resolve())))

    # ------------------------------------------------------------------ disk
    def save(self) -> Path:
        if self.directory is None:
            raise PopulationError(f"this {self.side} population is in memory only; give it a directory to save it")
        self.directory.mkdir(parents=True, exist_ok=True)
        doc = {"format": POPULATION_FORMAT, "side": self.side, "env_id": self.env_id,
               "members": [{k: v for k, v in asdict(m).items() if v is not None} for m in self.members]}
        path = self.directory / POPULATION_FILE
        write_atomic(path, json.dumps(doc, indent=2).encode(), what="population index")
        return path

    @classmethod
    def load(cls, path: str | Path) -> "Population":
        """Read a population directory (or its ``population.json``)."""
        p = Path(path)
        index = p / POPULATION_FILE if p.is_dir() or not p.suffix else p
        if not index.is_file():
            raise PopulationError(f"{path} is not a population: it has no {POPULATION_FILE} (a self-play run writes one per side "
                                  "under <run>/<side>/population)")
        try:
            doc = json.loads(index.read_text())
            if not isinstance(doc, dict):
                raise PopulationError(f"{index} is not a population index: it holds a JSON {type(doc).__name__}, not an object; "
                                      "restore it from the run (a self-play run writes one per side)")
            if doc.get("format") != POPULATION_FORMAT:
                raise PopulationError(f"{index} has format {doc.get('format')}; this reciperl reads format {POPULATION_FORMAT}")
            members = [Member(str(m["name"]), int(m.get("step", 0)), m.get("path"), m.get("builtin")) for m in doc["members"]]
            pop = cls(index.parent, str(doc["side"]), str(doc["env_id"]), members)
        except PopulationError:
            raise
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
            raise PopulationError(f"{index} is damaged ({type(e).__name__}: {e}); restore it from the run's checkpoints") from None
        except RecursionError:  # a crafted index nested thousands of levels deep
            raise PopulationError(f"{index} is damaged: its JSON is nested too deeply to read; restore it from the run's "
                                  "checkpoints") from None
        if not pop.members:
            raise PopulationError(f"population {pop.directory} has no members yet; train at least one chunk or add one")
        return pop

    def checkpoint_of(self, member: Member) -> Path | None:
        if member.path is None:
            return None
        p = Path(member.path)
        return p if p.is_absolute() else self.directory / p

    def check(self, side: str | None = None, env_id: str | None = None) -> None:
        """Refuse a population of another side or env in one line."""
        if side is not None and self.side != side:
            raise PopulationError(f"population {self.directory} holds {self.side} policies, not {side} ones")
        if env_id is not None and self.env_id != env_id:
            raise PopulationError(f"population {self.directory} was trained on {self.env_id}, not {env_id}")
        for m in self.members:
            ck = self.checkpoint_of(m)
            if ck is not None and not ck.is_file():
                raise PopulationError(f"member {m.name} of {self.directory}: checkpoint {ck} is missing")

    def policy(self, member: Member, device: str = "cpu") -> Any:
        """The member's policy: a :class:`~reciperl.policies.TrainedPolicy` or a built-in expert."""
        if member.builtin is not None:
            from reciperl.experts import builtin_expert

            return builtin_expert(member.builtin)
        from reciperl.policies import policy_from_state

        ck = self.checkpoint_of(member)
        sd = load_checkpoint(ck)
        if sd.get("side") not in (None, self.side):
            raise PopulationError(f"member {member.name} of {self.directory} is a {sd['side']} checkpoint in a {self.side} population")
        return policy_from_state(sd, ck, device)


__all__ = ["Member", "POPULATION_FILE", "Population", "PopulationError"]
