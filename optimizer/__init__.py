"""pfsm's design loop as a library.

    from optimizer import SearchConfig, search

    result = search(SearchConfig(mission="foraging", budget=2000, seed=1), "runs/s1", workers=2,
                    on_event=lambda e: print(e["event"]), rrd="runs/s1/search.rrd")
    print(result.best_fsm, result.best_test_score, result.recording)

`SearchConfig` holds every setting (`SearchConfig.from_toml(path)` reads them from a file), `search` runs
or resumes a search in its directory, and `SearchResult` is what it returns. docs/api.md has a worked example.
"""

from optimizer.config import SearchConfig, fresh_seeds
from optimizer.event_log import read_config
from optimizer.loop import search
from optimizer.result import SearchResult

__all__ = ["SearchConfig", "SearchResult", "fresh_seeds", "read_config", "search"]
