"""Rerun recordings of runs and searches. Nothing in `sim` or `estimators` imports this package.

    from viz import open_recording, close_recording, record_run, run_blueprint, SearchRecorder

    rec = open_recording("run.rrd")              # or spawn=True, connect="rerun+http://host:9876/proxy"
    rec.send_blueprint(run_blueprint(fsm=fsm, mission="foraging"))    # frames the graph and the arena
    record_run(rec, fsm, "foraging", simulate(fsm, "foraging", 1, record_poses=True))
    close_recording(rec)

`open_recording` returns None when no sink is asked for, and importing this package does not
import rerun: commands without `--rrd/--spawn/--connect` pay nothing. See docs/viz.md.
"""

from __future__ import annotations

from viz.blueprints import run_blueprint, run_views, runs_blueprint, search_blueprint
from viz.graph_layout import state_labels
from viz.run import Timelines, record_run, record_simulations
from viz.search import SearchRecorder
from viz.sinks import close_recording, open_recording, recording, wants_recording

__all__ = ["open_recording", "close_recording", "recording", "wants_recording", "record_run", "record_simulations",
           "Timelines", "state_labels", "run_blueprint", "runs_blueprint", "run_views", "search_blueprint",
           "SearchRecorder"]
