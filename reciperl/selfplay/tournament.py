"""Tournaments between checkpoint populations: every (attacker, defender) pair, all pairs batched.

The protocol of chapter 5 of the thesis "Autonomous Drone Control: A Reinforcement Learning
Approach" (Hansen): each attacker checkpoint plays each defender checkpoint ``matches`` times (the
thesis: 100 × 100 checkpoints, 5 matches per pair, 50,000 combats), deterministic policies, and the
game records feed the ratings of :mod:`reciperl.selfplay.ratings`.

:func:`play_tournament` plays all games in **one** vectorised combat env of ``num_envs`` envs, every
env holding its own pair. Game ``g`` (``0 ≤ g < pairs × matches``) is match ``g // pairs`` of pair
``g % pairs``; pair ``p`` is attacker ``a = p mod A`` against defender ``d = (p div A + a) mod D``
(a bijection that cycles both sides' members fastest, so consecutive games, and therefore the envs
of any moment, spread evenly over the members: the stacked forwards of
:mod:`reciperl.selfplay.stacked` then pad little). Env ``e`` starts with game ``e``. When its
episode ends, the outcome of that game is ``info["outcome"][e]`` of that step (the env auto-resets in
the same step, so the next observation is already a fresh episode's) and is added once to its pair's
counts; the env takes the next unplayed game (a running counter, assigned to the done envs in index
order with one ``arange``) and goes idle (member ``-1``, actions unrecorded) once none is left. The
loop ends when every game has been recorded; each game is assigned before it starts and recorded when
it ends, so no game is dropped or counted twice, and a short game is never favoured over a long
one. There is no Python loop over pairs or envs: bookkeeping is a few tensor ops per step.

The env runs with ``evaluation=True`` (no random episode starts: every game is a whole episode from
its spawn). Spawns are drawn by the env's generator (seeded with ``seed``) in the order the envs
reset, so the same seed, env count and players replay the same games; another env count gives
other, identically distributed spawns. Outcome → score (``reciperl.envs.drones.combat``'s codes): interception or the attacker's
lone crash → defender win; target reached or the defender's lone crash → attacker win; time-out or
both crashing → draw. The results keep the counts of all six outcomes per pair as well.

Players come from populations (:class:`~reciperl.selfplay.population.Population`, a directory written
by a self-play run as ``<run>/<side>/population``), self-play run directories, single runs or
checkpoints, built-in scripted controllers (``builtin:combat-attacker``) or policy objects. Each
player has a name unique in the tournament; with several sources on one side the names are
prefixed by the source's label (the run's name).

Results: :class:`TournamentResults` is a :class:`~reciperl.selfplay.ratings.MatchResults` (rows =
attackers, columns = defenders) with the per-pair outcome breakdown and metadata: env id and options,
matches, seed, env count, both sides' players (name, step, source, label), ``players_id`` (a hash of
the env and both player lists: results with the same ``players_id`` can be combined) and
``tournament_id`` (that plus matches, seed, env count and precision: one run). Saved as JSON
(:func:`save_results` / :func:`load_results`).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np
import torch

from reciperl import __version__
from reciperl.selfplay.population import POPULATION_FILE, Member, Population, PopulationError
from reciperl.selfplay.ratings import MatchResults

RESULTS_KIND = "reciperl-tournament"
RESULTS_FORMAT = 1
SIDES = ("attacker", "defender")
COMBAT_ID = "reciperl/Combat-v0"
#: single-agent env ids whose checkpoints may play one side of the combat game
SIDE_ENV_IDS = {"attacker": "reciperl/CombatAttacker-v0", "defender": "reciperl/CombatDefender-v0"}
#: built-in controllers of the combat game, by side
SCRIPTED = {"attacker": "combat-attacker", "defender": "combat-defender"}
#: outcome names in ``info["outcome"]`` code order (``reciperl.envs.drones.combat.OUTCOMES``)
OUTCOMES = ("draw_timeout", "interception", "target_reached", "attacker_crash", "defender_crash", "both_crash")
ATTACKER_WINS = ("target_reached", "defender_crash")
DEFENDER_WINS = ("interception", "attacker_crash")
DRAWS = ("draw_timeout", "both_crash")
#: default number of parallel envs (the most a tournament uses; fewer when it has fewer games)
DEFAULT_ENVS = 4096


def _one_line(msg: str) -> str:
    return " ".join(str(msg).split())


# ---------------------------------------------------------------------------------- players
@dataclass
class Player:
    """One tournament player: a population member, a checkpoint, a scripted controller or a policy object."""

    name: str  #: unique in the tournament (both sides)
    side: str
    step: int = 0  #: training env steps (0 for scripted controllers)
    member: str = ""  #: its name in its source (the population member's name)
    label: str = ""  #: the source's label (a run's name, ``scripted``): the method / run it belongs to
    source: str = ""  #: population directory, checkpoint path, ``builtin:NAME`` or ``object``
    checkpoint: str | None = None
    builtin: str | None = None
    policy: Any = field(default=None, repr=False, compare=False)  #: a given (or loaded) policy

    @property
    def kind(self) -> str:
        return "scripted" if self.builtin else "checkpoint" if self.checkpoint else "object"

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "step": self.step, "member": self.member, "label": self.label, "kind": self.kind,
                "source": self.source}

    def identity(self) -> list[Any]:
        """What makes two tournaments' players the same: name, step, member, label, kind (not file paths)."""
        return [self.name, self.step, self.member, self.label, self.kind]


def _check_side(side: str) -> str:
    if side not in SIDES:
        raise ValueError(f"side must be 'attacker' or 'defender', not {side!r}")
    return side


def _population_label(pop: Population) -> str:
    d = pop.directory.resolve()
    if d.name == "population" and d.parent.name in SIDES:  # <run>/<side>/population
        return d.parent.parent.name
    return d.name


def _builtin_player(name: str, side: str) -> Player:
    """A built-in combat controller (``reciperl.experts.combat.COMBAT_BUILTINS``) playing ``side``."""
    from reciperl.experts import BUILTIN_EXPERTS
    from reciperl.experts.combat import COMBAT_BUILTINS

    if name not in COMBAT_BUILTINS:
        known = "unknown" if name not in BUILTIN_EXPERTS else "not a controller of the combat game"
        raise PopulationError(f"builtin:{name} is {known}; the combat game's built-in controllers are "
                              + ", ".join(f"builtin:{n}" for n in COMBAT_BUILTINS))
    if side not in COMBAT_BUILTINS[name][0]:
        can = ", ".join(f"builtin:{n}" for n, (sides, _) in COMBAT_BUILTINS.items() if side in sides)
        article = "an" if side[0] in "aeiou" else "a"
        raise PopulationError(f"builtin:{name} is the scripted {' or '.join(COMBAT_BUILTINS[name][0])}, not {article} {side}; "
                              f"the {side}'s built-in controllers: {can}")
    return Player(name, side, 0, name, "scripted", f"builtin:{name}", builtin=name)


def _population_players(pop: Population, side: str, env_id: str, every: int) -> list[Player]:
    if not len(pop):
        raise PopulationError(f"population {pop.directory} has no members; train at least one chunk or add one")
    if pop.side != side:
        raise PopulationError(f"population {pop.directory} holds {pop.side} policies, not {side} ones; "
                              f"pass it as the {pop.side}s")
    if pop.env_id not in (env_id, SIDE_ENV_IDS.get(side)):
        raise PopulationError(f"population {pop.directory} was trained on {pop.env_id}, not {env_id}")
    label = _population_label(pop)
    members = subsample(pop.members, every)
    out = []
    for m in members:
        if m.builtin is not None:
            p = _builtin_player(m.builtin, side)
            out.append(replace(p, name=m.name, member=m.name))
            continue
        ck = pop.checkpoint_of(m)
        if ck is None or not ck.is_file():
            raise PopulationError(f"member {m.name} of population {pop.directory}: checkpoint {ck} is missing")
        out.append(Player(m.name, side, int(m.step), m.name, label, str(pop.directory), checkpoint=str(ck)))
    return out


def subsample(members: Sequence[Member], every: int) -> list[Member]:
    """Every ``every``-th trained member, counted back from the last one (the final checkpoint is always
    kept), plus every scripted member (the yardstick), in the population's order."""
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    trained = [k for k, m in enumerate(members) if m.builtin is None]
    keep = set(trained[::-1][::every]) | {k for k, m in enumerate(members) if m.builtin is not None}
    return [m for k, m in enumerate(members) if k in keep]


def _checkpoint_player(path: Path, side: str, env_id: str, label: str | None = None) -> Player:
    from reciperl.io.checkpoint import load_checkpoint
    from reciperl.io.rundir import checkpoint_path

    ck = checkpoint_path(path) if path.is_dir() else path
    if not ck.is_file():
        raise PopulationError(f"{path} holds no checkpoint ({ck} is missing); pass a population directory, a run or a .pt file")
    try:
        sd = load_checkpoint(ck)
    except Exception as e:  # noqa: BLE001 - one line naming the file
        raise PopulationError(_one_line(str(e))) from None
    _check_state(sd, ck, side, env_id)
    name = label or (path.name if path.is_dir() else ck.parent.parent.name if ck.name == "last.pt" else ck.stem)
    p = Player(name, side, int(sd.get("step", 0) or 0), name, name, str(ck.resolve()), checkpoint=str(ck))
    p.policy = None
    return p


def _check_state(sd: dict[str, Any], where: Path, side: str, env_id: str) -> None:
    s = sd.get("side")
    if s is not None and s != side:
        raise PopulationError(f"checkpoint {where} is a {s} checkpoint, not a {side} one; pass it as the {s}s")
    eid = sd.get("env_id") or ""
    other = SIDES[1 - SIDES.index(side)]
    if eid == SIDE_ENV_IDS[other]:
        raise PopulationError(f"checkpoint {where} was trained as the {other} ({eid}), not the {side}")
    if eid and eid not in (env_id, SIDE_ENV_IDS[side]):
        raise PopulationError(f"checkpoint {where} was trained on {eid}, not {env_id}; give checkpoints of the combat game")


def _resolve_string(spec: str, side: str, env_id: str, every: int, runs_dir: str | Path) -> list[list[Player]]:
    from reciperl.experts import BUILTIN_EXPERTS, BUILTIN_PREFIX

    if spec.startswith(BUILTIN_PREFIX):
        return [[_builtin_player(spec[len(BUILTIN_PREFIX):], side)]]
    p = Path(spec)
    if not p.exists() and spec in BUILTIN_EXPERTS:
        return [[_builtin_player(spec, side)]]
    if not p.exists() and (Path(runs_dir) / spec).exists():
        p = Path(runs_dir) / spec
    if not p.exists():
        raise PopulationError(f"{spec}: no such population, run or checkpoint (and not a scripted controller: "
                              f"builtin:{SCRIPTED[side]})")
    if p.is_dir():
        for cand in (p, p / "population", p / side / "population"):  # a population, a side's sub-run, a self-play run
            if (cand / POPULATION_FILE).is_file():
                return [_population_players(Population.load(cand), side, env_id, every)]
        other = SIDES[1 - SIDES.index(side)]
        if (p / other / "population" / POPULATION_FILE).is_file():
            raise PopulationError(f"{p} is a self-play run with a {other} population but no {side} one")
    elif p.name == POPULATION_FILE:
        return [_population_players(Population.load(p), side, env_id, every)]
    return [[_checkpoint_player(p, side, env_id)]]


def _resolve(spec: Any, side: str, env_id: str, every: int, runs_dir: str | Path) -> list[list[Player]]:
    """Players of ``spec`` grouped by source (one list per population, run, checkpoint or object)."""
    if isinstance(spec, Population):
        return [_population_players(spec, side, env_id, every)]
    if isinstance(spec, Player):
        if spec.side != side:
            raise PopulationError(f"player {spec.name} plays the {spec.side}, not the {side}")
        return [[spec]]
    if isinstance(spec, (str, Path)):
        items = [s.strip() for s in str(spec).split(",")] if isinstance(spec, str) else [str(spec)]
        if len(items) > 1:
            return [g for s in items if s for g in _resolve_string(s, side, env_id, every, runs_dir)]
        return _resolve_string(items[0], side, env_id, every, runs_dir)
    if isinstance(spec, tuple) and len(spec) == 2 and isinstance(spec[0], str) and callable(spec[1]):
        name, pol = spec
        return [[Player(name, side, 0, name, name, "object", policy=pol)]]
    if callable(spec):
        name = str(getattr(spec, "name", "") or type(spec).__name__)
        return [[Player(name, side, 0, name, name, "object", policy=spec)]]
    if isinstance(spec, Iterable):
        groups: list[list[Player]] = []
        given: list[bool] = []  # whether each group is one Player object given as such
        for s in spec:
            for g in _resolve(s, side, env_id, every, runs_dir):
                direct = isinstance(s, Player) and s.kind != "scripted"
                if direct and given and given[-1] and groups[-1][-1].label == s.label:
                    groups[-1].extend(g)  # Player objects of one run, given one by one, stay one source
                    continue
                groups.append(g)
                given.append(direct)
        return groups
    raise PopulationError(f"cannot make {side}s of a {type(spec).__name__}; give a population, a directory or checkpoint "
                          f"path, builtin:{SCRIPTED[side]} or a policy")


def _unique(names: list[str]) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for n in names:
        k = seen.get(n, 0)
        seen[n] = k + 1
        out.append(n if k == 0 else f"{n}#{k + 1}")
    return out


def resolve_players(spec: Any, side: str, env_id: str = COMBAT_ID, every: int = 1,
                    runs_dir: str | Path = "runs") -> list[Player]:
    """The players of one side from ``spec``: a :class:`Population`, a path (population directory,
    self-play run directory, run directory, checkpoint), ``builtin:NAME``, a comma-separated string of
    those, a policy object or ``(name, policy)``, or a list of any of these. ``every`` keeps every
    ``every``-th trained member of each population (see :func:`subsample`).

    With several sources, names are prefixed ``<label>/`` (the source's run name) where that keeps
    them apart; remaining duplicates get ``#2``, ``#3``. Checkpoints are loaded by :func:`load_players`.
    """
    _check_side(side)
    groups = [g for g in _resolve(spec, side, env_id, every, runs_dir) if g]
    if not groups:
        raise PopulationError(f"no {side}s: the {side} populations have no checkpoints")
    if len(groups) > 1:
        labels = _unique([g[0].label for g in groups])
        for lab, g in zip(labels, groups):
            for p in g:
                p.label = lab
                if p.kind != "scripted" and p.name != lab:
                    p.name = f"{lab}/{p.name}"
    players = [p for g in groups for p in g]
    for p, n in zip(players, _unique([p.name for p in players])):
        p.name = n
    return players


def _separate_sides(att: list[Player], dfn: list[Player]) -> None:
    both = {p.name for p in att} & {p.name for p in dfn}
    for p in att + dfn:
        if p.name in both:
            p.name = f"{p.side}:{p.name}"


def load_players(players: Sequence[Player], env_id: str = COMBAT_ID, device: str | torch.device = "cpu") -> list[Any]:
    """Each player's policy: loaded checkpoints (checked for env and side), scripted controllers, objects."""
    from reciperl.experts import builtin_expert
    from reciperl.io.checkpoint import load_checkpoint
    from reciperl.policies import policy_from_state

    out = []
    for p in players:
        if p.policy is not None:
            out.append(p.policy)
            continue
        if p.builtin is not None:
            from reciperl.experts.combat import COMBAT_BUILTINS, combat_builtin

            p.policy = combat_builtin(p.builtin, p.side) if p.builtin in COMBAT_BUILTINS else builtin_expert(p.builtin)
        else:
            ck = Path(p.checkpoint)
            try:
                sd = load_checkpoint(ck)
                _check_state(sd, ck, p.side, env_id)
                p.policy = policy_from_state(sd, ck, device)
            except PopulationError:
                raise
            except Exception as e:  # noqa: BLE001 - one line naming the player
                raise PopulationError(f"{p.side} {p.name}: {_one_line(str(e))}") from None
        _check_actions(p)
        out.append(p.policy)
    return out


def _check_actions(p: Player) -> None:
    import gymnasium as gym

    space = getattr(p.policy, "action_space", None)
    if (isinstance(space, gym.spaces.Box) and tuple(space.shape) != (4,)) or isinstance(space, gym.spaces.Discrete):
        raise PopulationError(f"{p.side} {p.name} acts in {space}, but the combat game's actions are Box(-1, 1, (4,))")


def players_id(env_id: str, env_options: dict[str, Any], attackers: Sequence[Player], defenders: Sequence[Player]) -> str:
    """Hash of the env, its options and both player lists (names, steps, members, labels, kinds)."""
    doc = {"env_id": env_id, "env_options": env_options, "attackers": [p.identity() for p in attackers],
           "defenders": [p.identity() for p in defenders]}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]


# ---------------------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class TournamentResults(MatchResults):
    """Game counts of a tournament (rows = attackers, columns = defenders), with the outcome breakdown and metadata."""

    outcomes: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, len(OUTCOMES)), np.int64))
    """int64 ``[attackers, defenders, 6]``: games of each pair ending in each outcome (``OUTCOMES`` order)."""
    meta: dict[str, Any] = field(default_factory=dict)
    """env id and options, matches, seed, env count, players, ids, timing (see the module docstring)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        o = np.asarray(self.outcomes)
        if o.shape != (*self.shape, len(OUTCOMES)) or (o < 0).any():
            raise ValueError(f"TournamentResults.outcomes must be counts of shape {(*self.shape, len(OUTCOMES))}, got {o.shape}")
        o = o.astype(np.int64, copy=True)
        if not (np.array_equal(_sum(o, ATTACKER_WINS), self.wins_row) and np.array_equal(_sum(o, DEFENDER_WINS), self.wins_col)
                and np.array_equal(_sum(o, DRAWS), self.draws)):
            raise ValueError("TournamentResults: the outcome counts do not add up to the wins and draws")
        o.setflags(write=False)
        object.__setattr__(self, "outcomes", o)

    @classmethod
    def from_outcomes(cls, attackers: Sequence[str], defenders: Sequence[str], outcomes: np.ndarray,
                      meta: dict[str, Any] | None = None) -> TournamentResults:
        o = np.asarray(outcomes, dtype=np.int64)
        return cls(tuple(attackers), tuple(defenders), _sum(o, ATTACKER_WINS), _sum(o, DEFENDER_WINS), _sum(o, DRAWS), o,
                   dict(meta or {}))

    # ---------------------------------------------------------------- views
    @property
    def match_results(self) -> MatchResults:
        """The plain game counts (rows = attackers)."""
        return MatchResults(self.row_names, self.col_names, self.wins_row, self.wins_col, self.draws)

    def defender_view(self) -> MatchResults:
        """The counts with defenders as rows (a defender's win rate against each attacker)."""
        return MatchResults(self.col_names, self.row_names, self.wins_col.T, self.wins_row.T, self.draws.T)

    @property
    def tournament_id(self) -> str:
        return str(self.meta.get("tournament_id", ""))

    @property
    def players_id(self) -> str:
        return str(self.meta.get("players_id", ""))

    def outcome_totals(self, rows: Sequence[int] | None = None, cols: Sequence[int] | None = None) -> dict[str, int]:
        """Games per outcome over all pairs (or the given attacker rows / defender columns)."""
        o = self.outcomes
        if rows is not None:
            o = o[list(rows)]
        if cols is not None:
            o = o[:, list(cols)]
        return {k: int(o[..., i].sum()) for i, k in enumerate(OUTCOMES)}

    def outcome_rates(self) -> dict[str, float]:
        """Shares of all games: each outcome, and ``attacker_win`` / ``defender_win`` / ``draw``."""
        t = self.outcome_totals()
        n = max(sum(t.values()), 1)
        r = {k: v / n for k, v in t.items()}
        r["attacker_win"] = sum(t[k] for k in ATTACKER_WINS) / n
        r["defender_win"] = sum(t[k] for k in DEFENDER_WINS) / n
        r["draw"] = sum(t[k] for k in DRAWS) / n
        return r

    def side_players(self, side: str) -> list[dict[str, Any]]:
        """Metadata of one side's players (name, step, member, label, kind, source), in results order."""
        key = {"attacker": "attackers", "defender": "defenders"}[_check_side(side)]
        return list(self.meta.get(key) or [{"name": n, "step": 0, "label": "", "kind": "?"}
                                           for n in (self.row_names if side == "attacker" else self.col_names)])

    # ---------------------------------------------------------------- disk
    def to_json(self) -> dict[str, Any]:
        doc = {"kind": RESULTS_KIND, "format": RESULTS_FORMAT, **self.meta, "results": MatchResults.to_dict(self),
               "outcomes": {k: self.outcomes[..., i].tolist() for i, k in enumerate(OUTCOMES)}}
        return doc

    @classmethod
    def from_json(cls, doc: dict[str, Any], where: str = "results") -> TournamentResults:
        if not isinstance(doc, dict) or doc.get("kind") != RESULTS_KIND:
            raise ValueError(f"{where} is not a tournament results file (no \"kind\": \"{RESULTS_KIND}\"); "
                             "write one with `reciperl tournament ... --out FILE`")
        if doc.get("format") != RESULTS_FORMAT:
            raise ValueError(f"{where} has results format {doc.get('format')}; this reciperl reads format {RESULTS_FORMAT}")
        try:
            res = MatchResults.from_dict(doc["results"])
            o = np.stack([np.asarray(doc["outcomes"][k], dtype=np.int64).reshape(res.shape) for k in OUTCOMES], -1)
            meta = {k: v for k, v in doc.items() if k not in ("kind", "format", "results", "outcomes")}
            out = cls(res.row_names, res.col_names, res.wins_row, res.wins_col, res.draws, o, meta)
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(_one_line(f"{where} is damaged ({type(e).__name__}: {e}); play the tournament again")) from None
        for side, names in (("attackers", out.row_names), ("defenders", out.col_names)):
            if side in meta and [p.get("name") for p in meta[side]] != list(names):
                raise ValueError(f"{where} is damaged: its {side} metadata names other players than its counts")
        return out


def _sum(o: np.ndarray, names: Sequence[str]) -> np.ndarray:
    return sum(o[..., OUTCOMES.index(k)] for k in names)  # type: ignore[return-value]


def save_results(results: TournamentResults, path: str | Path) -> Path:
    """Write ``results`` as JSON (atomically)."""
    from reciperl.io.checkpoint import write_atomic

    if not isinstance(results, TournamentResults):
        raise ValueError(f"save_results needs TournamentResults (from play_tournament), got {type(results).__name__}")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(p, json.dumps(results.to_json(), indent=1).encode(), what="tournament results", retry="run the tournament again")
    return p


def load_results(path: str | Path) -> TournamentResults:
    """Read a results file written by :func:`save_results` (one ``ValueError`` line if it is not one)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"results file {p} does not exist")
    try:
        doc = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(_one_line(f"{p} is not a tournament results file: not JSON ({e})")) from None
    except RecursionError:  # a crafted file nested thousands of levels deep
        raise ValueError(f"{p} is not a tournament results file: its JSON is nested too deeply to read; "
                         "write one with `reciperl tournament ... --out FILE`") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{p} is not a tournament results file: it holds a JSON {type(doc).__name__}, not an object; "
                         "write one with `reciperl tournament ... --out FILE`")
    try:
        return TournamentResults.from_json(doc, str(p))
    except RecursionError:
        raise ValueError(f"{p} is not a tournament results file: its entries are nested too deeply; "
                         "write one with `reciperl tournament ... --out FILE`") from None


def _describe_players(meta: dict[str, Any], key: str) -> str:
    names = [p["name"] for p in meta.get(key, [])]
    shown = ", ".join(names[:3]) + (f", ... ({len(names)})" if len(names) > 3 else "")
    return shown or "none"


def _other_tournament(where: str, a: dict[str, Any], b: dict[str, Any], what: str) -> ValueError:
    for key in ("attackers", "defenders"):
        if [p["name"] for p in a.get(key, [])] != [p["name"] for p in b.get(key, [])]:
            return ValueError(f"{where} is from another tournament: its {key} are {_describe_players(a, key)}, "
                              f"{what} {_describe_players(b, key)}")
    for key in ("env_id", "env_options"):
        if a.get(key) != b.get(key):
            return ValueError(f"{where} is from another tournament: its {key} is {a.get(key)}, {what} {b.get(key)}")
    return ValueError(f"{where} is from another tournament (players {a.get('players_id')} vs {b.get('players_id')}: "
                      "the players' steps or sources differ)")


def combine_results(results: Sequence[TournamentResults], names: Sequence[str] | None = None) -> TournamentResults:
    """Summed counts of several runs of the **same** tournament (same players, env and options; e.g. other
    seeds). A results file of another tournament, or the same run twice, is one ``ValueError`` line."""
    rs = list(results)
    if not rs:
        raise ValueError("combine_results needs at least one results")
    where = list(names) if names is not None else [f"results {k}" for k in range(len(rs))]
    first = rs[0]
    seen: dict[str, str] = {}
    for r, w in zip(rs, where):
        if not isinstance(r, TournamentResults):
            raise ValueError(f"{w} is not TournamentResults (load it with load_results)")
        if r.players_id != first.players_id or (r.row_names, r.col_names) != (first.row_names, first.col_names):
            raise _other_tournament(w, r.meta, first.meta, f"while {where[0]}'s are")
        if r.tournament_id and r.tournament_id in seen:
            raise ValueError(f"{w} is the same tournament run as {seen[r.tournament_id]} (id {r.tournament_id}); "
                             "combining a run with itself counts its games twice")
        seen[r.tournament_id] = w
    if len(rs) == 1:
        return first
    o = sum(r.outcomes for r in rs)
    meta = dict(first.meta)
    meta["combined"] = [r.meta.get("tournament_id") for r in rs]
    meta["seed"] = [r.meta.get("seed") for r in rs]
    meta["matches"] = sum(int(r.meta.get("matches", 0)) for r in rs)
    meta["tournament_id"] = hashlib.sha256("+".join(sorted(map(str, meta["combined"]))).encode()).hexdigest()[:16]
    for k in ("wall_time_s", "env_steps", "game_steps"):
        meta[k] = sum(float(r.meta.get(k, 0) or 0) for r in rs)
    return TournamentResults.from_outcomes(first.row_names, first.col_names, o, meta)


def _bare(name: str) -> str:
    for side in SIDES:
        if name.startswith(f"{side}:"):
            return name[len(side) + 1:]
    return name


def check_players(results: TournamentResults, attackers: Any = None, defenders: Any = None, every: int = 1,
                  where: str = "the results", runs_dir: str | Path = "runs") -> None:
    """Refuse, in one line, results whose players are not these populations' (``every`` as in the tournament)."""
    env_id = results.meta.get("env_id", COMBAT_ID)
    for side, spec in (("attacker", attackers), ("defender", defenders)):
        if spec is None:
            continue
        got = resolve_players(spec, side, env_id, every, runs_dir)
        have = results.side_players(side)
        key = f"{side}s"
        if [_bare(p["name"]) for p in have] != [p.name for p in got]:
            raise _other_tournament(where, results.meta, {**results.meta, key: [p.to_dict() for p in got]},
                                    "while the given populations' are")
        if [int(p.get("step", 0)) for p in have] != [p.step for p in got]:
            raise ValueError(f"{where} is from another tournament: its {key} have training steps "
                             f"{[p.get('step') for p in have][:4]}, the given population's {[p.step for p in got][:4]}")


# ---------------------------------------------------------------------------------- the tournament
def pair_members(pair: torch.Tensor, n_att: int, n_def: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Attacker and defender of pair indices ``[0, A·D)``: ``a = p mod A``, ``d = (p div A + a) mod D``."""
    a = pair % n_att
    return a, (pair // n_att + a) % n_def


#: steps between the sync-free game loop's reads of the recorded-game count
SYNC_EVERY = 16


def _play_sync_free(env: Any, stacks: dict[str, Any], need_state: bool, obs: dict[str, torch.Tensor], a_idx: torch.Tensor,
                    d_idx: torch.Tensor, counts: torch.Tensor, n_env: int, n_a: int, n_d: int, total: int,
                    progress: Callable[[dict[str, Any]], None] | None, t0: float) -> tuple[int, int]:
    """:func:`play_tournament`'s game loop without a host sync between reads (see ``sync_free`` there);
    updates ``a_idx``, ``d_idx`` and ``counts`` in place; returns the env steps and game steps played."""
    dev, pairs, n_out = counts.device, n_a * n_d, len(OUTCOMES)
    next_game = torch.full((), n_env, dtype=torch.long, device=dev)
    recorded = torch.zeros((), dtype=torch.long, device=dev)
    game_steps = torch.zeros((), dtype=torch.long, device=dev)
    env_steps, last = 0, time.perf_counter()
    while True:
        for _ in range(SYNC_EVERY):
            state = env.state() if need_state else None
            actions = {"attacker": stacks["attacker"](obs["attacker"], a_idx, state),
                       "defender": stacks["defender"](obs["defender"], d_idx, state)}
            obs, _, _, _, info = env.step(actions)
            env_steps += n_env
            if not info:  # an env that resets only when some game ended says so without a tensor (no sync)
                continue
            done = info["done"] & (a_idx >= 0)  # idle envs (a_idx = d_idx = -1) record nothing
            d = done.long()
            cell = (a_idx.clamp_min(0) * n_d + d_idx.clamp_min(0)) * n_out + info["outcome"].clamp_min(0)
            counts.index_add_(0, cell, d)  # +0 for the envs whose game goes on
            game_steps += (info["episode_length"] * d).sum()
            new = next_game + d.cumsum(0) - 1  # the k-th finished env (in env order) gets game next_game + k
            k = d.sum()
            recorded += k
            next_game += k
            na, nd = pair_members(new % pairs, n_a, n_d)
            live = new < total
            a_idx.copy_(torch.where(done, torch.where(live, na, -1), a_idx))
            d_idx.copy_(torch.where(done, torch.where(live, nd, -1), d_idx))
        got = int(recorded)  # the loop's one read of the device per SYNC_EVERY steps
        if progress is not None and time.perf_counter() - last > 5.0:
            last = time.perf_counter()
            progress({"games": got, "total": total, "elapsed": last - t0})
        if got >= total:
            return env_steps, int(game_steps)


def play_tournament(attackers: Any, defenders: Any, matches: int = 5, env_id: str = COMBAT_ID, seed: int = 0,
                    num_envs: int | None = None, device: str | torch.device = "cpu",
                    env_options: dict[str, Any] | None = None, every: int = 1, precision: str = "float32",
                    runs_dir: str | Path = "runs",
                    progress: Callable[[dict[str, Any]], None] | None = None,
                    sync_free: bool | None = None) -> TournamentResults:
    """Play every (attacker, defender) pair ``matches`` times, all pairs batched in one vectorised env.

    ``attackers`` / ``defenders``: anything :func:`resolve_players` takes (a :class:`Population`, a
    population / run directory or checkpoint path, ``builtin:combat-attacker``, a comma-separated
    string, a policy, or a list). ``num_envs`` parallel envs (default ``min(games, 4096)``), reset
    with ``seed``; ``env_options`` the env's options (``observation``: ``state`` or ``egocentric``, ...);
    ``every`` subsamples each population (:func:`subsample`); ``precision`` the stacked forwards'
    (``float32``, or the faster approximate ``bfloat16``). ``progress`` is called every ~5 s with
    ``{"games", "total", "elapsed"}``. Returns :class:`TournamentResults` (module docstring).

    ``sync_free`` (default: on for a GPU): the game loop never waits for the device within
    :data:`SYNC_EVERY` steps: finished games are counted and replaced by masked, full-width
    operations (a running count gives each finished env its next game, in env order, as the indexed
    path does), and the host reads the number of recorded games once per :data:`SYNC_EVERY` steps.
    The same env gives the same counts either way; the sync-free loop steps its idle envs a few
    steps longer at the end.
    """
    from reciperl.envs.multiagent import make_multiagent_env
    from reciperl.selfplay.stacked import StackedPolicies

    if env_id not in (COMBAT_ID,):
        raise ValueError(f"tournaments are defined for the combat game {COMBAT_ID}, not {env_id}")
    if not (isinstance(matches, int) and matches >= 1):
        raise ValueError(f"matches must be a whole number >= 1, got {matches!r}")
    t0 = time.perf_counter()
    att = resolve_players(attackers, "attacker", env_id, every, runs_dir)
    dfn = resolve_players(defenders, "defender", env_id, every, runs_dir)
    _separate_sides(att, dfn)
    opts = dict(env_options or {})
    n_a, n_d = len(att), len(dfn)
    pairs = n_a * n_d
    total = pairs * matches
    n_env = int(num_envs) if num_envs is not None else min(total, DEFAULT_ENVS)
    if n_env < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    n_env = min(n_env, total)
    env = make_multiagent_env(env_id, n_env, device, options=opts)
    env.evaluation = True
    obs_mode = getattr(env, "observation", "state")
    stacks = {}
    for side, ps in (("attacker", att), ("defender", dfn)):
        pols = load_players(ps, env_id, device)
        try:
            stacks[side] = StackedPolicies(pols, side, obs_mode, names=[p.name for p in ps], precision=precision,
                                           device=device)
        except ValueError as e:
            raise PopulationError(f"{side} {e}") from None
    need_state = stacks["attacker"].needs_state or stacks["defender"].needs_state
    t_load = time.perf_counter() - t0

    dev = env.device
    game = torch.arange(n_env, device=dev)
    a_idx, d_idx = pair_members(game % pairs, n_a, n_d)
    next_game = n_env
    counts = torch.zeros(pairs * len(OUTCOMES), dtype=torch.long, device=dev)  # [(attacker, defender, outcome)]
    recorded = 0
    env_steps = 0
    game_steps = 0
    obs = env.reset(seed=seed)
    t1 = last = time.perf_counter()
    if sync_free if sync_free is not None else dev.type != "cpu":
        with torch.no_grad():
            env_steps, game_steps = _play_sync_free(env, stacks, need_state, obs, a_idx, d_idx, counts, n_env, n_a, n_d,
                                                    total, progress, t0)
        recorded = total
    with torch.no_grad():
        while recorded < total:
            state = env.state() if need_state else None
            actions = {"attacker": stacks["attacker"](obs["attacker"], a_idx, state),
                       "defender": stacks["defender"](obs["defender"], d_idx, state)}
            obs, _, _, _, info = env.step(actions)
            env_steps += n_env
            if not info:
                continue
            done = info["done"] & (a_idx >= 0)  # idle envs (a_idx = d_idx = -1) record nothing
            idx = done.nonzero().squeeze(1)
            k = int(idx.numel())
            if k == 0:
                continue
            out = info["outcome"][idx]
            cell = (a_idx[idx] * n_d + d_idx[idx]) * len(OUTCOMES) + out
            counts.index_add_(0, cell, torch.ones_like(cell))
            game_steps += int(info["episode_length"][idx].sum())
            recorded += k
            new = next_game + torch.arange(k, device=dev)
            next_game += k
            na, nd = pair_members(new % pairs, n_a, n_d)
            live = new < total
            a_idx[idx] = torch.where(live, na, -1)
            d_idx[idx] = torch.where(live, nd, -1)
            if progress is not None and time.perf_counter() - last > 5.0:
                last = time.perf_counter()
                progress({"games": recorded, "total": total, "elapsed": last - t0})
    wall = time.perf_counter() - t0
    play = time.perf_counter() - t1
    o = counts.view(n_a, n_d, len(OUTCOMES)).cpu().numpy()
    pid = players_id(env_id, opts, att, dfn)
    meta: dict[str, Any] = {
        "reciperl_version": __version__, "env_id": env_id, "env_options": opts, "observation": obs_mode,
        "matches": matches, "seed": seed, "num_envs": n_env, "precision": precision, "every": every,
        "players_id": pid,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "games": total, "wall_time_s": round(wall, 3), "play_time_s": round(play, 3), "load_time_s": round(t_load, 3),
        "env_steps": env_steps, "game_steps": game_steps, "torch_threads": torch.get_num_threads(),
        "attackers": [p.to_dict() for p in att], "defenders": [p.to_dict() for p in dfn],
    }
    meta["tournament_id"] = hashlib.sha256(json.dumps([pid, matches, seed, n_env, precision]).encode()).hexdigest()[:16]
    return TournamentResults.from_outcomes([p.name for p in att], [p.name for p in dfn], o, meta)


def summary_rows(results: TournamentResults) -> list[tuple[str, str]]:
    """Two-column rows for a printed summary: games, timing, outcome rates."""
    m = results.meta
    games = results.total_games
    wall = float(m.get("wall_time_s", 0) or 0)
    play = float(m.get("play_time_s", wall) or wall)
    rates = results.outcome_rates()
    rows = [
        ("players", f"{len(results.row_names)} attackers x {len(results.col_names)} defenders"),
        ("games", f"{games:,} ({m.get('matches', '?')} per pair)"),
        ("envs", f"{m.get('num_envs', '?')}"),
        ("wall time", f"{wall:.1f} s (loading {float(m.get('load_time_s', 0) or 0):.1f} s)"),
        ("games/s", f"{games / play:,.0f}" if play > 0 else "-"),
        ("env-steps/s", f"{float(m.get('env_steps', 0)) / play:,.0f}" if play > 0 else "-"),
        ("mean game length", f"{float(m.get('game_steps', 0)) / max(games, 1):.1f} steps"),
        ("attacker / defender / draw", f"{rates['attacker_win']:.1%} / {rates['defender_win']:.1%} / {rates['draw']:.1%}"),
    ]
    rows += [(k.replace("_", " "), f"{rates[k]:.1%}") for k in OUTCOMES]
    return rows


__all__ = ["COMBAT_ID", "DEFAULT_ENVS", "OUTCOMES", "Player", "TournamentResults", "check_players", "combine_results",
           "load_players", "load_results", "pair_members", "play_tournament", "players_id", "resolve_players",
           "save_results", "subsample", "summary_rows"]
