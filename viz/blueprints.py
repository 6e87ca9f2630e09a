"""Default layouts, so a recording opens with arena, FSM graph, timelines and plots side by side."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import rerun.blueprint as rrb

ARENA_BOUNDS = (-1.35, 1.35)


def _panels(timeline: str) -> list[rrb.BlueprintPart]:
    """Time panel on `timeline`; the blueprint and selection panels folded away to leave room for the views."""
    import rerun.blueprint as rrb

    return [rrb.TimePanel(timeline=timeline, state="expanded"), rrb.BlueprintPanel(state="collapsed"),
            rrb.SelectionPanel(state="collapsed")]


def run_views(prefix: str = "run", name: str | None = None) -> rrb.Container:
    """The views of one run logged by `record_run` under `prefix`: arena | FSM graph + description | plots."""
    import rerun.blueprint as rrb

    arena = rrb.Spatial2DView(origin=prefix, contents=[f"{prefix}/arena/**"], name="arena (robots by state)",
                              visual_bounds=rrb.VisualBounds2D(x_range=ARENA_BOUNDS, y_range=ARENA_BOUNDS))
    graph = rrb.GraphView(origin=f"{prefix}/fsm", name="FSM: robots per state")
    text = rrb.TextDocumentView(origin=f"{prefix}/description", name="run")
    plots = rrb.Vertical(
        rrb.TimeSeriesView(origin=f"{prefix}/plots/objective", name="objective o_t"),
        rrb.TimeSeriesView(origin=f"{prefix}/plots/reward", name="reward r_t"),
        rrb.TimeSeriesView(origin=f"{prefix}/plots/state_counts", name="robots per state"),
        rrb.StateTimelineView(origin=f"{prefix}/state_timeline", name="state of each robot"),
    )
    return rrb.Horizontal(arena, rrb.Vertical(graph, text, row_shares=[3, 1]), plots,
                          column_shares=[2.2, 1.4, 1.6], name=name)


def run_blueprint(prefix: str = "run", timeline: str = "step") -> rrb.Blueprint:
    """Blueprint of a recording holding one run (`pfsm simulate --rrd`)."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(run_views(prefix), *_panels(timeline))


def runs_blueprint(prefixes: Sequence[str], timeline: str = "step") -> rrb.Blueprint:
    """Blueprint of several runs on the same timelines, one tab each (the first one shown)."""
    import rerun.blueprint as rrb

    tabs = rrb.Tabs(*[run_views(p, f"run {p.rsplit('/', 1)[-1]}") for p in prefixes], active_tab=0)
    return rrb.Blueprint(tabs, *_panels(timeline))


def search_blueprint(accepted: Sequence[tuple[str, str]] = (), root: str = "search") -> rrb.Blueprint:
    """Blueprint of a search: scores, estimate vs measured, neighbourhood predictions, decision log,
    and one tab per replayed accepted FSM (`accepted` lists (entity prefix, tab name), oldest first)."""
    import rerun.blueprint as rrb

    plots = rrb.Vertical(
        rrb.TimeSeriesView(origin=f"{root}/scores", name="measured score vs simulations"),
        rrb.Spatial2DView(origin=f"{root}/estimate_vs_measured", name="predicted gain (x) vs measured gain (y)"),
        rrb.BarChartView(origin=f"{root}/neighbourhood/predictions", name="predicted gains of the visible candidates"),
    )
    log = rrb.Vertical(
        rrb.TextLogView(origin=f"{root}/log", name="decisions"),
        rrb.TextDocumentView(origin=f"{root}/current", name="current FSM"),
        row_shares=[2, 1],
    )
    if accepted:
        runs: rrb.Container | rrb.View = rrb.Tabs(*[run_views(p, n) for p, n in accepted],
                                                 active_tab=len(accepted) - 1)
        parts = rrb.Horizontal(plots, runs, log, column_shares=[1.3, 3.2, 1.1])
    else:
        parts = rrb.Horizontal(plots, log, column_shares=[2, 1])
    return rrb.Blueprint(parts, *_panels("simulations"))
