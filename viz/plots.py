"""A scatter plot with axes, ticks, titles and a legend, drawn in a rerun 2D view.

Rerun's 2D views have no plot axes, so `log_framed_scatter` draws them: the points keep their values,
a transform at `<root>/plot` maps the square range of all points (x and y share it: predicted and
measured are in the same units) onto a fixed PLOT_W x PLOT_H frame drawn in the view's own units
(`<root>/frame`: axes, ticks, titles, legend), with +y up. Give the view `SCATTER_BOUNDS` as its
visual bounds. The search recording (`viz.search`) and the experiment reports (`viz.report`) use it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    import rerun as rr

Colour = tuple[int, ...]
PLOT_W, PLOT_H = 2.4, 1.0  # the frame, in view units (wider than tall, like its view)
SCATTER_BOUNDS = ((-0.3, PLOT_W + 1.5), (-PLOT_H - 0.22, 0.26))  # the view: frame, titles, legend on the right
TEXT = (70, 70, 70)  # a label's box takes its point's colour: dark boxes, light text
DIAGONAL = (160, 160, 160)


def log_framed_scatter(rec: rr.RecordingStream, root: str, xy: npt.ArrayLike, *, colours: Sequence[Colour],
                       labels: Sequence[str], x_title: str, y_title: str, legend: Sequence[tuple[str, Colour]],
                       diagonal: str = "predicted = measured", zero_lines: bool = False,
                       static_points: bool = False, empty: str | None = None) -> None:
    """Points (x, y) with the diagonal y = x, named `diagonal` (and, with `zero_lines`, the lines x = 0 and y = 0).

    The frame and the transform are static, re-logged with each call: a finished file shows the final
    range at every time, so nothing rescales as the time cursor moves. `static_points`: the points too
    (a fixed figure) instead of at the current time (a growing scatter). `empty`: a note drawn in the middle of
    the frame while there is no point (at the time of each call), saying why the plot is empty.
    """
    import rerun as rr

    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)  # finite: the caller leaves out what is not
    span = xy if len(xy) else np.array([(-1.0, 1.0)])  # none yet: +-1
    lo, hi = float(span.min()), float(span.max())
    if zero_lines:
        lo, hi = min(lo, 0.0), max(hi, 0.0)
    pad = 0.06 * (hi - lo) if hi > lo else max(abs(hi), 1.0)
    lo, hi = lo - pad, hi + pad
    sx, sy = PLOT_W / (hi - lo), PLOT_H / (hi - lo)  # view units per unit; the view's y points down
    rec.log(f"{root}/plot", rr.Transform3D(translation=(-lo * sx, lo * sy, 0.0), scale=(sx, -sy, 1.0)), static=True)
    if len(xy):
        rec.log(f"{root}/plot/points", rr.Points2D(xy, colors=colours, labels=labels, radii=[-5.0],
                                                   show_labels=False, draw_order=30.0), static=static_points)
    rec.log(f"{root}/plot/diagonal", rr.LineStrips2D([[(lo, lo), (hi, hi)]], radii=[-1.0], colors=[DIAGONAL],
                                                     show_labels=False, labels=[diagonal]),
            static=True)
    if zero_lines:
        rec.log(f"{root}/plot/zero", rr.LineStrips2D([[(lo, 0.0), (hi, 0.0)], [(0.0, lo), (0.0, hi)]],
                                                     radii=[-0.5], colors=[(90, 90, 90)]), static=True)
    grey = (220, 220, 220)
    ticks = np.linspace(lo + pad, hi - pad, 5)
    frame = f"{root}/frame"
    rec.log(f"{frame}/axes", rr.LineStrips2D([[(0.0, 0.0), (PLOT_W, 0.0)], [(0.0, 0.0), (0.0, -PLOT_H)]],
                                             radii=[-1.0], colors=[grey]), static=True)
    x_ticks = [((t - lo) * sx, 0.04) for t in ticks]
    y_ticks = [(-0.14, -(t - lo) * sy) for t in ticks]
    rec.log(f"{frame}/ticks", rr.Points2D(x_ticks + y_ticks, labels=[f"{t:.3g}" for t in ticks] * 2, radii=[-0.5],
                                          colors=[TEXT], show_labels=True), static=True)
    rec.log(f"{frame}/titles", rr.Points2D([(PLOT_W / 2, 0.17), (0.8, -PLOT_H - 0.12)],
                                           labels=[f"{x_title} →", f"↑ {y_title}"], radii=[-0.5], colors=[TEXT],
                                           show_labels=True), static=True)
    if empty is not None:
        note = f"{frame}/empty"
        if len(xy):  # static, as the frame: a finished file shows the note only if it never got a point
            rec.log(note, rr.Clear(recursive=False), static=True)
        else:
            rec.log(note, rr.Points2D([(PLOT_W / 2, -PLOT_H / 2)], labels=[empty], radii=[-0.5], colors=[TEXT],
                                      show_labels=True), static=True)
    x = PLOT_W + 0.8
    entries = [*legend, (f"line: {diagonal}", TEXT)]
    rec.log(f"{frame}/legend", rr.Points2D([(x, -PLOT_H + 0.05 + 0.25 * i) for i in range(len(entries))],
                                           labels=[name for name, _ in entries], colors=[c for _, c in entries],
                                           radii=[-5.0] * len(legend) + [-0.5], show_labels=True), static=True)
