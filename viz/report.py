"""An experiment report (`benchmarks/thesis_experiments.py`) as a rerun recording: its figures' data beside its text.

Entity paths (all static but the p_k curves, which are on the timeline `k`):

    report/text                          TextDocument: the markdown report
    report/scatter/<kind>/<estimator>    framed scatter (`viz.plots`): each target's measured mean (x) against
                                         the estimator's prediction (y), colour = base, the diagonal
    report/nse/<kind>                    BarChart: median NSE per estimator, in the order of report/nse/legend
    report/nse/legend                    TextDocument: bar index, estimator, value
    report/p_k/<ranking>                 Scalars at k = 1..4: mean p_k(N) over neighbourhoods per estimator, and
                                         the random and perfect rankings (local-search experiments only)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from viz.plots import SCATTER_BOUNDS, log_framed_scatter

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

ROOT = "report"
REPORT_APPLICATION_ID = "pfsm-report"
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
           (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]  # matplotlib's tab10, as the PNGs


def _safe(name: str) -> str:
    return name.replace("/", "_").replace(" ", "_")


def record_report(rec: rr.RecordingStream, *, markdown: str,
                  scatters: Mapping[str, Mapping[str, tuple[Sequence[float], Sequence[float], Sequence[str]]]],
                  nse_medians: Mapping[str, Mapping[str, float]],
                  p_k: Mapping[str, Sequence[float]] | None = None) -> None:
    """Log a report: `scatters[kind][estimator]` = (measured, predicted, base of each target);
    `nse_medians[kind][estimator]`; `p_k[ranking]` = mean p_k for k = 1, 2, ..."""
    import rerun as rr

    rec.send_blueprint(report_blueprint(scatters, nse_medians, p_k))
    rec.log(f"{ROOT}/text", rr.TextDocument(markdown, media_type="text/markdown"), static=True)
    for kind, by_estimator in scatters.items():
        for estimator, (measured, predicted, bases) in by_estimator.items():
            names = list(dict.fromkeys(bases))
            xy = np.column_stack([np.asarray(measured, float), np.asarray(predicted, float)])
            ok = np.isfinite(xy).all(axis=1)  # an estimator without a prediction for a target: not drawn
            kept = [b for b, k in zip(bases, ok, strict=True) if k]
            log_framed_scatter(rec, f"{ROOT}/scatter/{_safe(kind)}/{_safe(estimator)}", xy[ok],
                               colours=[PALETTE[names.index(b) % len(PALETTE)] for b in kept],
                               labels=kept, x_title="measured mean",
                               y_title=f"{estimator} prediction", diagonal="prediction = measured",
                               legend=[(b, PALETTE[i % len(PALETTE)]) for i, b in enumerate(names)],
                               static_points=True)
    for kind, medians in nse_medians.items():
        values = np.array([medians[e] for e in medians], dtype=np.float64)
        rec.log(f"{ROOT}/nse/{_safe(kind)}", rr.BarChart(np.nan_to_num(values, nan=0.0)), static=True)
    if nse_medians:
        first = next(iter(nse_medians.values()))
        rows = "\n".join(f"| {i} | {e} | " + " | ".join(f"{nse_medians[k][e]:.3g}" for k in nse_medians) + " |"
                         for i, e in enumerate(first))
        rec.log(f"{ROOT}/nse/legend", rr.TextDocument(
            "Median NSE per estimator (the bars, by index)\n\n| bar | estimator | " + " | ".join(nse_medians)
            + " |\n|---|---|" + "---|" * len(nse_medians) + "\n" + rows, media_type="text/markdown"), static=True)
    for name, values in (p_k or {}).items():
        rec.log(f"{ROOT}/p_k/{_safe(name)}", rr.SeriesLines(names=[name], widths=[2.5 if name in (
            "random", "perfect") else 1.5]), static=True)
        for k, value in enumerate(values, 1):
            rec.set_time("k", sequence=k)
            rec.log(f"{ROOT}/p_k/{_safe(name)}", rr.Scalars(float(value)))


def report_blueprint(scatters: Mapping[str, Mapping[str, object]], nse_medians: Mapping[str, object],
                     p_k: Mapping[str, object] | None) -> rrb.Blueprint:
    """Tabs: the text | per kind, a grid of scatters (one per estimator) | NSE bars | p_k."""
    import rerun.blueprint as rrb

    bounds = rrb.VisualBounds2D(x_range=SCATTER_BOUNDS[0], y_range=SCATTER_BOUNDS[1])
    tabs: list[rrb.View | rrb.Container] = [rrb.TextDocumentView(origin=f"{ROOT}/text", name="report")]
    for kind, by_estimator in scatters.items():
        tabs.append(rrb.Grid(*[rrb.Spatial2DView(origin=f"{ROOT}/scatter/{_safe(kind)}/{_safe(e)}", name=e,
                                                 visual_bounds=bounds) for e in by_estimator],
                             grid_columns=5, name=f"estimate vs measured: {kind}"))
    if nse_medians:
        bars = [rrb.BarChartView(origin=f"{ROOT}/nse/{_safe(k)}", name=f"median NSE: {k}",
                                 plot_legend=rrb.PlotLegend(visible=False)) for k in nse_medians]
        tabs.append(rrb.Horizontal(rrb.Vertical(*bars), rrb.TextDocumentView(origin=f"{ROOT}/nse/legend",
                                                                             name="bars"), name="NSE medians"))
    if p_k:
        tabs.append(rrb.TimeSeriesView(origin=f"{ROOT}/p_k", name="p_k(N) against k (lower is better)"))
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=0), rrb.TimePanel(state="collapsed"),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))
