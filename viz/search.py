"""A search as a rerun recording, fed by the search's event dicts (`optimizer.search.search(on_event=...)`).

Timelines: `simulations` (runs charged to the budget so far) and `iteration`. Entity paths:

    search/scores/{current,best}        Scalars: measured mean of the current and of the best FSM
    search/scores/{candidates,predictions,oracle}  points: each simulated candidate's measured mean and its estimate
    search/estimate_vs_measured/plot    Points2D (estimate, measured) of every simulated candidate so far,
                                        the diagonal and axes (a 2-D view; mirror transform so +y is up)
    search/neighbourhood/predictions    BarChart: the neighbourhood's predictions in rank order
    search/neighbourhood/ess            BarChart: their effective sample sizes (when the estimator gives them)
    search/estimate_error               Scalars: estimate - measured, per simulated candidate
    search/log                          TextLog: start, rankings, measurements, decisions and why, restarts, end
    search/current                      TextDocument: the current FSM
    search/accepted/<k>/...             one replayed run of the k-th current FSM (0: the initial one), as
                                        `record_run` logs it, on its own timelines accepted_<k>_step / _time
                                        and on `replay_step`, shared by all replays (pick it to play any tab)

The replays simulate the FSM once more with `record_poses=True` on the search's first seed, in this
process: one extra run per accepted FSM, never fed back to the search.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from viz.blueprints import search_blueprint
from viz.run import Timelines, record_run

if TYPE_CHECKING:
    import rerun as rr

REPLAY_TIMELINE = "replay_step"  # shared by every replayed run
Simulate = Callable[..., Any]  # sim.simulate's signature: (fsm, mission, seed, *, steps, robots, record_poses)
_OLD, _NEW = (110, 150, 200), (255, 140, 0)


def _canon(fsm_text: str) -> str:
    """FSM text without a leading `--fsm-config ID`, single-spaced (events log both forms)."""
    tokens = fsm_text.split()
    if tokens[:1] == ["--fsm-config"]:
        tokens = tokens[2:]
    return " ".join(tokens)


class SearchRecorder:
    """Callable event listener that records a search; chain it with other listeners.

    `replay_accepted` re-simulates each new current FSM (initial, accepted, restart) once with poses
    and logs that run; `simulate` replaces `sim.simulate` (tests). With `strict=False` (the CLI's
    choice) an error in the recorder is reported once as a warning and recording stops, so a
    visualisation problem never kills a long search.
    """

    def __init__(self, rec: rr.RecordingStream, *, replay_accepted: bool = True, simulate: Simulate | None = None,
                 root: str = "search", strict: bool = True) -> None:
        self.rec, self.root, self.replay_accepted, self.strict = rec, root, replay_accepted, strict
        self._simulate = simulate
        self.config: dict[str, Any] = {}
        self.seeds: list[int] = []
        self.iteration = 0
        self.budget_used = 0
        self.current_mean: float | None = None
        self.best_mean: float | None = None
        self.predictions: dict[str, tuple[float, str]] = {}
        self.points: list[tuple[float, float, int, str]] = []  # (estimate, measured, iteration, label)
        self.accepted: list[tuple[str, str]] = []  # (entity prefix, tab name) of the replayed runs
        self.replays: list[Any] = []  # the replayed RunResults, oldest first
        self.failed = False

    # -- plumbing ---------------------------------------------------------------------------------

    def __call__(self, event: dict[str, Any]) -> None:
        if self.failed:
            return
        try:
            handler = getattr(self, f"_on_{event['event']}", None)
            if handler is not None:
                handler(event)
        except Exception as exc:
            if self.strict:
                raise
            self.failed = True
            warnings.warn(f"rerun recording stopped after an error in the recorder: {exc!r}", stacklevel=2)

    def _time(self) -> None:
        self.rec.set_time("simulations", sequence=self.budget_used)
        self.rec.set_time("iteration", sequence=self.iteration)

    def _log(self, text: str, level: str = "INFO") -> None:
        import rerun as rr

        self._time()
        self.rec.log(f"{self.root}/log", rr.TextLog(text, level=level))

    def _scores(self) -> None:
        import rerun as rr

        self._time()
        if self.current_mean is not None:
            self.rec.log(f"{self.root}/scores/current", rr.Scalars(self.current_mean))
        if self.best_mean is not None:
            self.rec.log(f"{self.root}/scores/best", rr.Scalars(self.best_mean))

    def _set_current(self, fsm_text: str, mean: float, title: str) -> None:
        import rerun as rr

        self.current_mean = mean
        self.best_mean = mean if self.best_mean is None else max(self.best_mean, mean)
        self._scores()
        self.rec.log(f"{self.root}/current", rr.TextDocument(
            f"**{title}** (iteration {self.iteration}, {self.budget_used} simulations): measured mean "
            f"**{mean:.6g}**\n\n`{fsm_text}`", media_type="text/markdown"))
        if self.replay_accepted:
            self._replay(fsm_text, title)

    def _replay(self, fsm_text: str, title: str) -> None:
        """Simulate the FSM once with poses (first seed of the search) and log it as accepted run k."""
        simulate = self._simulate
        if simulate is None:
            from sim import simulate
        k = len(self.accepted)
        c = self.config
        seed = self.seeds[0] if self.seeds else c.get("seed", 0)
        run = simulate(fsm_text, c["mission"], seed, steps=c["steps"], robots=c["robots"], record_poses=True)
        prefix = f"{self.root}/accepted/{k}"
        record_run(self.rec, fsm_text, c["mission"], run, prefix=prefix,
                   timelines=Timelines(f"accepted_{k}_step", f"accepted_{k}_time", shared_step=REPLAY_TIMELINE),
                   note=f"{title}: current FSM #{k} of the search, from iteration {self.iteration} "
                        f"({self.budget_used} simulations); replayed on the search's first seed. Play it on "
                        f"timeline accepted_{k}_step, or on {REPLAY_TIMELINE} (all replays side by side).")
        self.replays.append(run)
        self.accepted.append((prefix, f"#{k} {title}"))
        self._log(f"replayed current FSM #{k} ({title}) on seed {seed}: score {run.score:.6g}; "
                  f"timeline accepted_{k}_step", "DEBUG")
        self.rec.send_blueprint(search_blueprint(self.accepted, self.root))

    # -- events -----------------------------------------------------------------------------------

    def _on_start(self, event: dict[str, Any]) -> None:
        import rerun as rr

        self.config, self.seeds = dict(event["config"]), list(event.get("seeds", []))
        c = self.config
        self.rec.send_blueprint(search_blueprint((), self.root))
        self.rec.log(f"{self.root}/scores/candidates",
                     rr.SeriesPoints(names=["candidate (measured)"], colors=[_OLD], marker_sizes=[3.0]), static=True)
        self.rec.log(f"{self.root}/scores/predictions",
                     rr.SeriesPoints(names=["candidate (estimate)"], colors=[(200, 200, 200)], markers=["cross"],
                                     marker_sizes=[3.0]), static=True)
        self.rec.log(f"{self.root}/scores/oracle",
                     rr.SeriesPoints(names=["oracle (measured, off budget)"], colors=[(120, 120, 120)],
                                     marker_sizes=[2.0]), static=True)
        self.rec.log(f"{self.root}/scores/current", rr.SeriesLines(names=["current"], colors=[(44, 160, 44)]),
                     static=True)
        self.rec.log(f"{self.root}/scores/best", rr.SeriesLines(names=["best"], colors=[(214, 39, 40)]), static=True)
        self.rec.log(f"{self.root}/estimate_vs_measured/plot", rr.Transform3D(scale=(1.0, -1.0, 1.0)), static=True)
        self._log(f"search started: mission {c.get('mission')}, ranker {c.get('estimator')} "
                  f"(rank by {c.get('rank_by')}), budget {c.get('budget')} runs, {c.get('runs')} runs per FSM, "
                  f"top-k {c.get('top_k')}, {c.get('neighbours')} neighbours, seed {c.get('seed')}")

    def _on_measure(self, event: dict[str, Any]) -> None:
        import rerun as rr

        self.iteration, self.budget_used = event["iteration"], event["budget_used"]
        role, mean, label = event["role"], float(event["mean"]), event.get("label", "")
        self._log(f"it {self.iteration}: measured {role} {label!r}: mean {mean:.6g} over {len(event['scores'])} "
                  f"runs ({event['charged_runs']} charged, {self.budget_used} used)", "DEBUG")
        self._time()
        if role == "initial":
            self._set_current(event["fsm"], mean, "initial")
        elif role == "oracle":
            self.rec.log(f"{self.root}/scores/oracle", rr.Scalars(mean))
        elif role == "candidate":
            self.rec.log(f"{self.root}/scores/candidates", rr.Scalars(mean))
            found = self.predictions.get(_canon(event["fsm"]))
            if found is not None:
                estimate = found[0]
                self.rec.log(f"{self.root}/scores/predictions", rr.Scalars(estimate))
                self.rec.log(f"{self.root}/estimate_error", rr.Scalars(estimate - mean))
                self.points.append((estimate, mean, self.iteration, label))
                self._scatter()

    def _on_neighbourhood(self, event: dict[str, Any]) -> None:
        import rerun as rr

        self.iteration = event["iteration"]
        candidates, order = event["candidates"], event["order"]
        self.predictions = {_canon(c["fsm"]): (float(c["prediction"]), c.get("label", ""))
                            for c in candidates if c.get("prediction") is not None}
        self._time()
        top = order[: int(self.config.get("top_k", 3))]
        if self.predictions:
            ranked = np.array([candidates[i].get("prediction", np.nan) for i in order], dtype=np.float64)
            self.rec.log(f"{self.root}/neighbourhood/predictions", rr.BarChart(ranked, color=_NEW))
            ess = [candidates[i].get("ess") for i in order]
            if all(e is not None for e in ess):
                self.rec.log(f"{self.root}/neighbourhood/ess", rr.BarChart(np.array(ess, dtype=np.float64)))
            best = ", ".join(f"{candidates[i]['label']!r} ({candidates[i]['prediction']:.4g})" for i in top)
        else:
            best = ", ".join(repr(candidates[i]["label"]) for i in top)
        self._log(f"it {self.iteration}: {len(candidates)} neighbours ranked by {event['ranker']}"
                  f" ({event.get('rank_by', 'estimate')}); first: {best}")

    def _on_decision(self, event: dict[str, Any]) -> None:
        self.iteration, self.budget_used = event["iteration"], event["budget_used"]
        if event["accepted"]:
            self._log(f"it {self.iteration}: ACCEPTED {event['label']!r}: {event['reason']}", "INFO")
            self._set_current(event["fsm"], float(event["mean"]), f"it {self.iteration}: {event['label']}")
        else:
            self._log(f"it {self.iteration}: rejected (best candidate {event['label']!r}): {event['reason']}", "DEBUG")
            self._scores()

    def _on_restart(self, event: dict[str, Any]) -> None:
        self.iteration = event["iteration"]
        self._log(f"it {self.iteration}: no improvement for {self.config.get('patience')} iterations; restart "
                  f"from a perturbed best (measured {event['mean']:.6g})", "WARN")
        self._set_current(event["fsm"], float(event["mean"]), f"it {self.iteration}: restart")

    def _on_end(self, event: dict[str, Any]) -> None:
        import rerun as rr

        self.budget_used = event["budget_used"]
        self._log(f"search ended ({event['reason']}): best measured mean {event['best_mean']:.6g}, "
                  f"{event['iterations']} iterations, {event['accepted']} accepted, {event['budget_used']} runs")
        self.rec.log(f"{self.root}/result", rr.TextDocument(
            f"**best FSM** (measured mean **{event['best_mean']:.6g}**; stopped: {event['reason']})\n\n"
            f"`{event['best_fsm']}`", media_type="text/markdown"))

    # -- the estimate-vs-measured scatter ---------------------------------------------------------

    def _scatter(self) -> None:
        """All simulated candidates so far as (estimate, measured), this iteration's highlighted,
        with the diagonal estimate = measured and labelled axes."""
        import rerun as rr

        path = f"{self.root}/estimate_vs_measured/plot"
        xy = np.array([(e, m) for e, m, _, _ in self.points], dtype=np.float64)
        lo, hi = float(xy.min()), float(xy.max())
        pad = 0.08 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.1
        lo, hi = lo - pad, hi + pad
        colours = [_NEW if it == self.iteration else _OLD for _, _, it, _ in self.points]
        labels = [f"it {it}: {label}" for _, _, it, label in self.points]
        self.rec.log(f"{path}/points", rr.Points2D(xy, colors=colours, labels=labels, radii=[-5.0], show_labels=False,
                                                   draw_order=30.0))
        self.rec.log(f"{path}/diagonal", rr.LineStrips2D([[(lo, lo), (hi, hi)]], radii=[-1.0], colors=[(160, 160, 160)],
                                                         labels=["estimate = measured"], show_labels=False))
        ticks = np.linspace(lo + pad, hi - pad, 4)
        span = hi - lo
        self.rec.log(f"{path}/axes", rr.LineStrips2D([[(lo, lo), (hi, lo)], [(lo, lo), (lo, hi)]], radii=[-1.0],
                                                     colors=[(220, 220, 220)]))
        tick_xy = [(t, lo - 0.03 * span) for t in ticks] + [(lo - 0.06 * span, t) for t in ticks]
        tick_labels = [f"{t:.3g}" for t in ticks] * 2
        self.rec.log(f"{path}/ticks", rr.Points2D(
            tick_xy + [(hi, lo - 0.09 * span), (lo, hi + 0.05 * span)],
            labels=tick_labels + ["estimate →", "measured ↑"], radii=[-1.0], colors=[(220, 220, 220)],
            show_labels=True))
