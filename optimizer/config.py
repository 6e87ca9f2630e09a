"""A search's settings (`SearchConfig`: everything that determines a search, kept in its log) and its test seeds."""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from optimizer.mutations import (
    MIXES,
    OPERATORS,
)
from sim.errors import PfsmError
from sim.fsm import parse_fsm
from sim.missions import get_mission

RANKERS = ("random", "all", "oracle")  # besides every estimator name
#: what the visible slots rank by, from `optimizer.evidence.predict_visible`'s fields: the point delta, expected gain,
#: probability of improvement, lower bound, or spread (the width of delta's bootstrap interval: how far the change
#: moves the traces' weights, whatever the sign; a race keeps the best and drops the bad cheaply, so it gains from
#: the candidates most likely to differ from the current: benchmarks/ranking_probe.py)
RANK_BY = {"estimate": lambda c: c["delta"], "ei": lambda c: c["expected_gain"], "p-improve": lambda c: c["p_improve"],
           "lcb": lambda c: c["lower"], "spread": lambda c: c["upper"] - c["lower"]}
PROGRESS = ("fresh", "accepted")
#: `--invisible-ranker` orders besides an estimator: a random order of the pool, or one that gives the slots to the
#: operators in turn (a random order of the operators, a random candidate of each): drawn uniformly, the share
#: went mostly to behaviour-parameter changes, the operator that spawns the most invisible candidates and buys
#: the least per run, and seldom to new states, which buy the most (benchmarks/ranker_in_search.py, section 4); in
#: turns it raced no more new states from elite 947 (benchmarks/search_efficiency.py, arm cued-ops: not better)
#: "history" ranks the pool by its operators' track record in this search (`history_order`): the search's form of
#: the local-search reports' operator rankings (benchmarks/thesis_experiments.py, OPERATOR_RANKINGS)
BLIND_ORDERS = ("random", "per-operator", "history")
SHARE_POOLS = ("invisible", "open")
TEST_MASTER = 2_147_483_647  # test seeds: derive_seeds(TEST_MASTER, n), the same for every search


@dataclass(frozen=True)
class SearchConfig:
    """Everything that determines a search; stored in the log so that `--resume` needs nothing else."""

    mission: str = "foraging"
    budget: int = 1000  # simulation runs the search may spend (the test runs at the end are extra)
    top_k: int = 6
    neighbours: int = 30
    runs: int = 10  # seeds an FSM must be measured on to be accepted (the same for every FSM)
    estimator: str = "dwis"  # an estimator name, or a ranker in RANKERS
    estimator_options: dict[str, Any] = field(default_factory=dict)
    #: see RANK_BY; the first ranked slot by the probability of improvement, the second by the width of the predicted
    #: gain's interval (a race profits from large changes, and D_WIS tells their sign: its point delta predicts what
    #: these picks then measure in every mission); the one ranking that met the elite target over 10 seeds
    #: (benchmarks/search_efficiency.py, arm cued-turns; the eleventh run)
    rank_by: str = "p-improve+spread"
    invisible_slots: int = 4  # of the top-k, for what the estimator cannot see (they buy more: ranker_in_search.py)
    invisible_ranker: str = "random"  # or "per-operator" (BLIND_ORDERS), or an estimator that sees them, e.g. "model"
    #: where the invisible share's slots draw from: "invisible" (the candidates the estimator cannot see) or
    #: "open" (at random over every open candidate the ranked slots left, visible ones included, as the
    #: random ranker draws: benchmarks/ranking_probe.py found no group, visible or invisible, that adds more
    #: to a race than another, and the top D_WIS predictions adding least)
    share_pool: str = "invisible"
    race_first: int = 2  # seeds of a race's first stage (0: no racing, every candidate on all --runs)
    race_alpha: float = 0.5  # level of the paired test that drops a candidate (0.5: as soon as it is behind)
    accept_alpha: float = 1.0  # level of the paired test a race winner must pass to count (1: any higher mean)
    population: int = 32  # random designs raced for the start when there is no --initial
    sideways: int = 3  # most consecutive sideways moves (a candidate equal to the current)
    restart_designs: int = 4  # perturbations of the best raced for a restart point (one is usually far worse)
    #: restarts 1, 1 + n, 1 + 2n, ... start from a race among --population new random designs instead of
    #: perturbations of the best, as irace samples afresh (0: never); an elite is a deep local optimum of the
    #: single mutations, and climbs from random designs reached above it (benchmarks/search_efficiency.py)
    diversify: int = 0
    rebaseline: bool = True  # measure each new current on fresh seeds: its selecting seeds flatter it
    #: read a candidate's run off the current's trace of the same seed where it provably does the same
    #: (sim.replay): such runs cost no simulation and no budget, and a candidate that is the current on
    #: every seed is not raced (half the elite search's runs went to those: benchmarks/search_efficiency.py)
    replay: bool = True
    #: with replay, also read off the current's trace a candidate that changes only parameters the runs
    #: could not tell: the same module as simulated, a parameter that never acted on that seed, or an
    #: exploration walk length under which every turn there lasts as it did (sim.replay); such changes took
    #: a fifth of the elite search's runs (off: the benchmark's param-twins arm did not show a score gain)
    replay_params: bool = False
    #: drop a raced candidate once its runs on every seed so far are the current's, bit for bit: a change that
    #: did not act there (an exploration walk length that never mattered) would only be raced on to a tie
    #: (off by default while benchmarks/search_efficiency.py compares it)
    drop_copies: bool = False
    seed: int = 0
    steps: int | None = None  # None: the mission's default_steps (set when the config is made)
    robots: int = 20
    #: the operator mix (optimizer.mutations.MIXES); "cued" draws new states entered on an occasional cue of
    #: their source: from elite 947 it lifted the median test score from 40.3 to 49.9 (benchmarks/search_efficiency.py)
    mix: str | dict[str, float] = "cued"
    max_states: int = 4
    patience: int = 8  # iterations without progress before restarting / stopping (0: never)
    #: what counts as progress for --patience: "fresh" (a new current whose fresh-seed mean beats every
    #: earlier current of this climb) or "accepted" (any accepted improvement, which noise also gives)
    progress: str = "fresh"
    restart: bool = True  # after `patience` failures, restart from a perturbed best instead of stopping
    initial: str | None = None  # AutoMoDe string; None: the winner of a race among random designs
    #: the best currents by fresh-seed mean (and the start) measured again at the end on 2 x --runs new
    #: seeds, the best of them returned: the best fresh mean of many currents flatters it (0: no final)
    finalists: int = 0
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
