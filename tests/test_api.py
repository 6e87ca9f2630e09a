"""The Python API as docs/api.md shows it: its example runs as written, and a second call resumes."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import optimizer
from optimizer import SearchConfig, SearchResult, search
from sim.errors import PfsmError

DOC = Path(__file__).parents[1] / "docs" / "api.md"


def _example() -> str:
    (code,) = [block for block in re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S) if "search(" in block]
    return code


def test_the_docs_example_runs_and_reports_what_it_promises(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(_example(), str(DOC), "exec"), namespace)
    result, seen = namespace["result"], namespace["seen"]
    assert isinstance(result, SearchResult)
    assert result.out_dir == "runs/api-example" and Path(result.recording).stat().st_size > 0
    assert result.best_test_score == result.best_test_mean  # AAC prints pfsm's objective as it is
    assert result.budget_used <= 60 and seen["start"] == 1 and seen["end"] == 1
    out = capsys.readouterr().out
    assert "best FSM: --nstates" in out and "recording: runs/api-example/search.rrd" in out


def test_a_second_call_resumes_the_finished_search_and_a_changed_config_is_refused(tmp_path):
    config = SearchConfig(mission="aac", budget=30, seed=2, steps=60, population=3, neighbours=4, runs=3,
                          test_runs=2)
    first = search(config, tmp_path / "s")
    again = search(config, tmp_path / "s")
    assert again == first and first.out_dir == str(tmp_path / "s") and first.recording is None
    with pytest.raises(PfsmError, match="another configuration"):
        search(SearchConfig(**{**config.to_dict(), "budget": 40}), tmp_path / "s")


def test_minimised_missions_report_the_score_as_argos_prints_it(tmp_path):
    result = search(SearchConfig(mission="spc", budget=20, seed=0, steps=60, population=2, neighbours=4, runs=2,
                                 test_runs=2), tmp_path / "spc")
    assert result.best_test_score == -result.best_test_mean > 0


def test_the_package_exports_the_few_names_a_user_needs():
    assert set(optimizer.__all__) == {"SearchConfig", "SearchResult", "fresh_seeds", "read_config", "search"}
