"""Default layouts, so a recording opens with arena, FSM graph, timelines and plots side by side.

Every plot spans the whole run (or search): rerun's time-series views otherwise show a window
around the time cursor. The graph view's forces are off, so nodes stay where `graph_layout` put them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from sim.fsm import FSM, parse_fsm
from sim.missions.base import Arena, Mission
from viz.arena import OUTSIDE_COLOUR, arena_of, view_bounds
from viz.graph_layout import graph_layout

if TYPE_CHECKING:
    import rerun.blueprint as rrb

SEARCH_TIMELINES = ("simulations", "iteration")


def _panels(timeline: str, play_state: str | None = None) -> list[rrb.BlueprintPart]:
    """Time panel on `timeline`, folded to its play bar; blueprint and selection panels folded away."""
    import rerun.blueprint as rrb

    return [rrb.TimePanel(timeline=timeline, state="collapsed", play_state=play_state),
            rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed")]


def whole_timeline() -> rrb.TimeAxis:
    """A time axis showing all the data of whichever timeline is active."""
    import rerun.blueprint as rrb

    everything = rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())
    return rrb.TimeAxis(view_range=everything)


def _series(origin: str, name: str, legend: bool = True, corner: str = "LeftTop",
            y_range: tuple[float, float] | None = None) -> rrb.TimeSeriesView:
    import rerun.blueprint as rrb

    return rrb.TimeSeriesView(origin=origin, name=name, axis_x=whole_timeline(),
                              axis_y=None if y_range is None else rrb.ScalarAxis(range=y_range),
                              plot_legend=rrb.PlotLegend(corner, visible=legend))


def _fsm(fsm: FSM | str) -> FSM:
    return parse_fsm(fsm, max_states=None) if isinstance(fsm, str) else fsm


def graph_view(origin: str, name: str, fsm: FSM | str | None = None) -> rrb.GraphView:
    """The FSM graph at the positions logged (no force layout), framed on its layout when `fsm` is given."""
    import rerun.blueprint as rrb
    import rerun.blueprint.archetypes as bpa

    bounds = None
    if fsm is not None:
        x, y = graph_layout(_fsm(fsm)).bounds()
        bounds = rrb.VisualBounds2D(x_range=x, y_range=y)
    return rrb.GraphView(origin=origin, name=name, visual_bounds=bounds,
                         force_link=bpa.ForceLink(enabled=False), force_many_body=bpa.ForceManyBody(enabled=False),
                         force_position=bpa.ForcePosition(enabled=False),
                         force_collision_radius=bpa.ForceCollisionRadius(enabled=False),
                         force_center=bpa.ForceCenter(enabled=False))


def arena_view(prefix: str, mission: str | Mission | Arena | None, states: int) -> rrb.Spatial2DView:
    import rerun.blueprint as rrb

    bounds = None
    if mission is not None:
        x, y = view_bounds(arena_of(mission), states)
        bounds = rrb.VisualBounds2D(x_range=x, y_range=y)
    return rrb.Spatial2DView(origin=prefix, contents=[f"{prefix}/arena/**"], name="arena (robots by state)",
                             visual_bounds=bounds, background=rrb.Background(color=OUTSIDE_COLOUR))


def lanes_view(prefix: str, name: str = "state of each robot (majority per 1 % of the run)") -> rrb.StateTimelineView:
    """The robots' lanes: a lane per robot (entities r01..r20), each named above it by its entity path.
    The viewer draws a lane 40 points high: 20 lanes need a view about 850 points high."""
    import rerun.blueprint as rrb

    return rrb.StateTimelineView(origin=f"{prefix}/robot_states", time_view=whole_timeline(), name=name)


def _run_plots(prefix: str) -> list[rrb.View]:
    """Objective, reward and robots per state of a run, each over the whole run."""
    return [_series(f"{prefix}/plots/objective", "objective o_t", legend=False),
            _series(f"{prefix}/plots/reward", "reward r_t (max per pixel)", legend=False),
            _series(f"{prefix}/plots/state_counts", "robots per state")]


def _graph_and_text(prefix: str, fsm: FSM | str | None) -> rrb.Tabs:
    """The FSM graph, and the run's description in a tab behind it."""
    import rerun.blueprint as rrb

    return rrb.Tabs(graph_view(f"{prefix}/fsm", "FSM: robots per state", fsm),
                    rrb.TextDocumentView(origin=f"{prefix}/description", name="run"), active_tab=0, name="FSM")


def run_views(prefix: str = "run", name: str | None = None, *, fsm: FSM | str | None = None,
              mission: str | Mission | Arena | None = None) -> rrb.Container:
    """The views of one run logged by `record_run` under `prefix`: arena | FSM graph (a tab: the description)
    over the plots | the 20 robot lanes, the whole height (they need it). `fsm` and `mission`, when given,
    frame the graph and the arena (light and legend included)."""
    import rerun.blueprint as rrb

    states = _fsm(fsm).n_states if fsm is not None else 0
    middle = rrb.Vertical(_graph_and_text(prefix, fsm), *_run_plots(prefix), row_shares=[3.0, 1, 1, 1.2])
    return rrb.Horizontal(arena_view(prefix, mission, states), middle, lanes_view(prefix),
                          column_shares=[1.7, 2.0, 1.3], name=name)


def run_blueprint(prefix: str = "run", timeline: str = "step", *, fsm: FSM | str | None = None,
                  mission: str | Mission | Arena | None = None) -> rrb.Blueprint:
    """Blueprint of a recording holding one run (`pfsm simulate --rrd`)."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(run_views(prefix, fsm=fsm, mission=mission), *_panels(timeline))


def runs_blueprint(prefixes: Sequence[str], timeline: str = "step", *, fsm: FSM | str | None = None,
                   mission: str | Mission | Arena | None = None) -> rrb.Blueprint:
    """Blueprint of several runs on the same timelines, one tab each (the first one shown)."""
    import rerun.blueprint as rrb

    tabs = rrb.Tabs(*[run_views(p, f"run {p.rsplit('/', 1)[-1]}", fsm=fsm, mission=mission) for p in prefixes],
                    active_tab=0)
    return rrb.Blueprint(tabs, *_panels(timeline))


def replay_views(prefix: str, name: str, fsm: FSM | str | None, mission: str | Mission | Arena | None) -> rrb.Container:
    """A replayed run in a search: arena and graph show its last step on the search's timelines and
    play it on `replay_step`; so do the plots tab's objective and reward, as whole-run bar charts on
    every timeline (in front) and as time series on `replay_step` (a tab behind each); the counts and
    the lanes, which need a step timeline, play on `replay_step` only."""
    import rerun.blueprint as rrb

    states = _fsm(fsm).n_states if fsm is not None else 0
    objective, reward, counts = _run_plots(prefix)
    bars = [rrb.BarChartView(origin=f"{prefix}/summary/objective", name="objective, whole run (at each 1 %)",
                             plot_legend=rrb.PlotLegend(visible=False)),
            rrb.BarChartView(origin=f"{prefix}/summary/reward", name="reward per 1 % of the run",
                             plot_legend=rrb.PlotLegend(visible=False))]
    plots = rrb.Vertical(rrb.Tabs(bars[0], objective), rrb.Tabs(bars[1], reward), counts, name="plots")
    tabs = rrb.Tabs(_graph_and_text(prefix, fsm), plots, lanes_view(prefix, "robot lanes (replay_step)"),
                    active_tab=0)
    return rrb.Horizontal(arena_view(prefix, mission, states), tabs, column_shares=[1.1, 1.0], name=name)


def search_blueprint(accepted: Sequence[tuple[str, str]] = (), root: str = "search", *,
                     fsms: Sequence[FSM | str | None] = (), mission: str | Mission | Arena | None = None,
                     scatter_bounds: tuple[tuple[float, float], tuple[float, float]] | None = None,
                     scores_range: tuple[float, float] | None = None) -> rrb.Blueprint:
    """Blueprint of a search on its `simulations` timeline: scores, estimate vs measured (and its error),
    neighbourhood predictions (and their ESS) | one tab per replayed accepted FSM (`accepted` lists
    (entity prefix, tab name), oldest first; `fsms` their FSMs) | current FSM and result; the decision
    log along the bottom. `scatter_bounds` frames the estimate-vs-measured plot, `scores_range` the y axis of the
    score plot."""
    import rerun.blueprint as rrb
    from rerun.blueprint.encodings import TextLogColumn, TimelineColumn

    scatter = rrb.Spatial2DView(origin=f"{root}/estimate_vs_measured", name="predicted vs measured gain",
                                visual_bounds=None if scatter_bounds is None else
                                rrb.VisualBounds2D(x_range=scatter_bounds[0], y_range=scatter_bounds[1]))
    plots = rrb.Vertical(
        _series(f"{root}/scores", "measured score vs simulations", corner="RightBottom",  # scores rise: free
                y_range=scores_range),
        rrb.Tabs(scatter, _series(f"{root}/estimate_error", "prediction error (predicted - measured gain)",
                                  legend=False)),
        rrb.Tabs(rrb.BarChartView(origin=f"{root}/neighbourhood/predictions",
                                  name="predicted gain over the current, by rank (names: right)",
                                  plot_legend=rrb.PlotLegend(visible=False)),
                 rrb.BarChartView(origin=f"{root}/neighbourhood/ess", name="effective sample size, by rank",
                                  plot_legend=rrb.PlotLegend(visible=False))),
        row_shares=[1.2, 1.3, 1],
    )
    texts = rrb.Vertical(
        rrb.Tabs(rrb.TextDocumentView(origin=f"{root}/current", name="current FSM"),
                 rrb.TextDocumentView(origin=f"{root}/result", name="result")),
        rrb.TextDocumentView(origin=f"{root}/neighbourhood/ranking", name="neighbourhood: candidates by rank"),
        row_shares=[1, 1.3])
    log = rrb.TextLogView(origin=f"{root}/log", name="decisions", columns=rrb.TextLogColumns(
        timeline_columns=[TimelineColumn(t) for t in SEARCH_TIMELINES],
        text_log_columns=[TextLogColumn("LogLevel"), TextLogColumn("Body"),
                          TextLogColumn("EntityPath", visible=False)]))
    if accepted:
        fsms = list(fsms) + [None] * (len(accepted) - len(fsms))
        # newest first: the tab it opens on is the latest accepted FSM, at the left of the strip where it shows
        runs = rrb.Tabs(*[replay_views(p, n, f, mission) for (p, n), f in reversed(list(zip(accepted, fsms,
                                                                                           strict=True)))],
                        active_tab=0)
        top = rrb.Horizontal(plots, runs, texts, column_shares=[1.8, 2.8, 1.0])
    else:
        top = rrb.Horizontal(plots, texts, column_shares=[2, 1])
    # "following": the time cursor goes to the latest data, so a finished file opens on the search's end
    return rrb.Blueprint(rrb.Vertical(top, log, row_shares=[3, 1]), *_panels(SEARCH_TIMELINES[0], "following"))
