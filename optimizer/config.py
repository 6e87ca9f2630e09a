"""A search's settings (`SearchConfig`: everything that determines a search, kept in its log) and its test seeds."""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from optimizer.mutations import MIXES, OPERATORS
from sim.errors import PfsmError
from sim.fsm import parse_fsm
from sim.missions import get_mission

RANKERS = ("random", "all", "oracle")  # besides every estimator name
#: what the visible slots rank by (`optimizer.evidence.predict_visible`'s fields); "spread" is the width of the
#: predicted gain's interval: the changes most likely to differ from the current, which a race profits from
RANK_BY = {"estimate": lambda c: c["delta"], "ei": lambda c: c["expected_gain"], "p-improve": lambda c: c["p_improve"],
           "lcb": lambda c: c["lower"], "spread": lambda c: c["upper"] - c["lower"]}
PROGRESS = ("fresh", "accepted")
#: `--invisible-ranker` orders besides an estimator: random, the operators in turn, or their record in this search
BLIND_ORDERS = ("random", "per-operator", "history")
SHARE_POOLS = ("invisible", "open")
TEST_MASTER = 2_147_483_647  # test seeds: derive_seeds(TEST_MASTER, n), the same for every search


@dataclass(frozen=True)
class SearchConfig:
    """Everything that determines a search; stored in the log so that `--resume` needs nothing else.

    The field names are the `pfsm search` options with _ for -; docs/search.md says how each default was chosen.
    """

    mission: str = "foraging"
    budget: int = 1000  # simulation runs the search may spend (the test runs at the end are extra)
    top_k: int = 6
    neighbours: int = 30
    runs: int = 10  # seeds an FSM must be measured on to be accepted (the same for every FSM)
    estimator: str = "dwis"  # an estimator name, or a ranker in RANKERS
    estimator_options: dict[str, Any] = field(default_factory=dict)
    rank_by: str = "p-improve+spread"  # keys of RANK_BY; several joined by + take the ranked slots in turns
    invisible_slots: int = 4  # of the top-k, for what the estimator cannot see (behaviour changes, new states)
    invisible_ranker: str = "random"  # or one of BLIND_ORDERS, or an estimator that sees them, e.g. "model"
    share_pool: str = "invisible"  # the invisible share draws from: the invisible candidates, or every open one
    race_first: int = 2  # seeds of a race's first stage (0: no racing, every candidate on all --runs)
    race_alpha: float = 0.5  # level of the paired test that drops a candidate (0.5: as soon as it is behind)
    accept_alpha: float = 1.0  # level of the paired test a race winner must pass to count (1: any higher mean)
    population: int = 32  # random designs raced for the start when there is no --initial
    sideways: int = 3  # most consecutive sideways moves (a candidate equal to the current)
    restart_designs: int = 4  # perturbations of the best raced for a restart point (one is usually far worse)
    diversify: int = 0  # restarts 1, 1 + n, ... start from new random designs instead of the best (0: never)
    rebaseline: bool = True  # measure each new current on fresh seeds: its selecting seeds flatter it
    replay: bool = True  # read a run off the current's trace where the candidate provably does the same (sim.replay)
    replay_params: bool = False  # also where only parameters changed that could not act on that seed
    drop_copies: bool = False  # drop a raced candidate whose runs so far are all the current's, bit for bit
    seed: int = 0
    steps: int | None = None  # None: the mission's default_steps (set when the config is made)
    robots: int = 20
    mix: str | dict[str, float] = "cued"  # the operator mix (optimizer.mutations.MIXES), or operator -> weight
    max_states: int = 4
    patience: int = 8  # iterations without progress before restarting / stopping (0: never)
    #: what counts as progress for --patience: "fresh" (a new current whose fresh-seed mean beats every earlier
    #: current of this climb) or "accepted" (any accepted improvement, which noise also gives)
    progress: str = "fresh"
    restart: bool = True  # after `patience` failures, restart from a perturbed best instead of stopping
    initial: str | None = None  # AutoMoDe string; None: the winner of a race among random designs
    finalists: int = 0  # the best currents measured again at the end on 2 x --runs new seeds (0: no final)
    test_runs: int = 30  # fresh seeds for the final score of the start and the best FSM (0: none)

    def __post_init__(self) -> None:
        mission = get_mission(self.mission)  # an unknown or broken mission fails here, in one line
        if self.steps is None:
            object.__setattr__(self, "steps", mission.default_steps)
        for name in ("budget", "top_k", "neighbours", "runs", "steps", "robots", "max_states", "population",
                     "restart_designs"):
            if getattr(self, name) < 1:
                raise PfsmError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(self, name)}")
        for name in ("patience", "invisible_slots", "race_first", "sideways", "test_runs", "finalists", "diversify"):
            if getattr(self, name) < 0:
                raise PfsmError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.race_alpha < 1:
            raise PfsmError(f"--race-alpha must be strictly between 0 and 1, got {self.race_alpha}")
        if not 0 < self.accept_alpha <= 1:
            raise PfsmError(f"--accept-alpha must be in (0, 1], got {self.accept_alpha}")
        if self.budget < self.runs:
            raise PfsmError(f"--budget {self.budget} is smaller than --runs {self.runs}: "
                            "not even the initial FSM can be measured")
        if self.budget - self.final_reserve < self.runs:
            raise PfsmError(f"--budget {self.budget} leaves less than --runs {self.runs} once --finalists "
                            f"{self.finalists} take their {self.final_reserve} runs")
        if self.progress not in PROGRESS:
            raise PfsmError(f"--progress must be one of {', '.join(PROGRESS)}, got {self.progress!r}")
        if not all(key in RANK_BY for key in self.rank_by.split("+")):
            raise PfsmError(f"--rank-by must be one of {', '.join(RANK_BY)}, or several joined by '+' (the ranked "
                            f"slots take turns), got {self.rank_by!r}")
        if isinstance(self.mix, str) and self.mix not in MIXES:
            raise PfsmError(f"unknown operator mix {self.mix!r}; known: {', '.join(MIXES)}")
        if isinstance(self.mix, dict) and any(name not in OPERATORS for name in self.mix):
            raise PfsmError(f"unknown mutation operator in the mix; known: {', '.join(OPERATORS)}")
        if self.initial is not None:
            parse_fsm(self.initial, max_states=self.max_states)
        if self.seed == TEST_MASTER:
            raise PfsmError(f"--seed {TEST_MASTER} is reserved: it derives the test seeds")
        if self.share_pool not in SHARE_POOLS:
            raise PfsmError(f"--share-pool must be one of {', '.join(SHARE_POOLS)}, got {self.share_pool!r}")
        if self.share_pool == "open" and self.invisible_ranker != "random":
            raise PfsmError("--share-pool open draws its slots at random: it takes no --invisible-ranker")
        if self.invisible_ranker not in BLIND_ORDERS:
            _check_estimator("--invisible-ranker", self.invisible_ranker, {})
        if self.estimator not in RANKERS:  # fail now, not after the initial FSM's simulations
            _check_estimator("--estimator", self.estimator, self.estimator_options)
        elif self.estimator_options:
            raise PfsmError(f"ranker {self.estimator!r} takes no estimator options")

    @property
    def default_out_dir(self) -> Path:
        """Where a search runs when no directory is given: runs/search-MISSION-SEED."""
        return Path("runs") / f"search-{self.mission}-{self.seed}"

    @property
    def final_reserve(self) -> int:
        """Runs kept back for the finalists: each of them and the start on 2 x --runs seeds."""
        return (self.finalists + 1) * 2 * self.runs if self.finalists else 0

    @property
    def loop_budget(self) -> int:
        """The runs the loop may spend before the finalists."""
        return self.budget - self.final_reserve

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SearchConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise PfsmError(f"unknown search option(s) {unknown}; known: {', '.join(sorted(names))}")
        return cls(**data)

    @classmethod
    def from_toml(cls, path: str | Path, **overrides: Any) -> SearchConfig:
        """Read a TOML file of options (the same names as the fields); `overrides` win."""
        try:
            data = tomllib.loads(Path(path).read_text())
        except OSError as exc:
            raise PfsmError(f"{path}: cannot read ({exc.strerror})") from None
        except tomllib.TOMLDecodeError as exc:
            raise PfsmError(f"{path}: invalid TOML ({exc})") from None
        return cls.from_dict({**data, **overrides})


def _check_estimator(flag: str, name: str, options: dict[str, Any]) -> None:
    from estimators import check_options, list_estimators

    infos = {info["name"]: info for info in list_estimators()}
    if name not in infos:
        known = [*infos, *RANKERS] if flag == "--estimator" else [*infos, *BLIND_ORDERS]
        raise PfsmError(f"{flag} {name!r}: known are {', '.join(known)}")
    check_options(name, options)  # every option's name and value (window=0, impossible='skip'), before any run


def fresh_seeds(n: int) -> list[int]:
    """The fresh seeds of the final scores: the same for every search, so searches compare on them."""
    from sim import derive_seeds

    return derive_seeds(TEST_MASTER, n)
