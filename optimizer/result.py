"""What a search returns (`SearchResult`): the best FSM with its honest score, the start's, and what was spent."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from sim.missions import get_mission

#: fields the event log does not keep: the mission is in its start event, and the places are this call's
UNLOGGED = ("mission", "out_dir", "recording")


@dataclass(frozen=True)
class SearchResult:
    """Means are pfsm's objective, which a search maximises (for a minimised mission such as SPC, the negated
    score); the `*_score` properties give them as ARGoS prints them."""

    best_fsm: str
    best_mean: float  # on the search's seeds: biased upwards, it selected the FSM
    best_test_mean: float | None  # on --test-runs fresh seeds: the honest score
    start_fsm: str
    start_mean: float
    start_test_mean: float | None
    budget_used: int  # runs simulated for the search
    test_runs_used: int  # runs simulated on the test seeds (not in the budget)
    replayed_runs: int  # candidate runs read off the current's traces (sim.replay): free, not in the budget
    iterations: int
    accepted: int
    reason: str  # why the search stopped
    estimator: str
    #: the ranker's track record in this search: Spearman between the predicted gain of the candidates it raced and
    #: their measured gain on the race's first stage (which every raced candidate reaches); None when undefined
    ranker_spearman: float | None = None
    ranker_candidates: int = 0
    mission: str = "foraging"
    #: where this call put its files (the run directory, which `search` resumes, and the .rrd if one was asked
    #: for); two results of the same search in two places compare equal
    out_dir: str | None = field(default=None, compare=False)
    recording: str | None = field(default=None, compare=False)

    @property
    def best_test_score(self) -> float | None:
        """The best FSM's fresh-seed mean as ARGoS prints the mission's score."""
        return None if self.best_test_mean is None else get_mission(self.mission).score(self.best_test_mean)

    @property
    def start_test_score(self) -> float | None:
        """The start's fresh-seed mean as ARGoS prints the mission's score."""
        return None if self.start_test_mean is None else get_mission(self.mission).score(self.start_test_mean)

    def logged(self) -> dict[str, Any]:
        """The fields the event log keeps (its `end` event)."""
        return {k: v for k, v in dataclasses.asdict(self).items() if k not in UNLOGGED}
