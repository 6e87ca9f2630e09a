"""A search as a rerun recording, fed by the search's event dicts (`optimizer.search(on_event=...)`).

Timelines: `simulations` (runs charged to the budget so far) and `iteration`. Entity paths:

    search/scores/{current,best}        Scalars: measured mean (search seeds) of the current and of the best FSM
                                        (a thin line over a wide translucent band, stepwise)
    search/scores/candidates            points: each raced candidate's mean once measured on all `runs` seeds
                                        (a race's partial stages and its drops are in the log only)
    search/scores/predictions           points: current mean + the estimator's predicted gain, for each such
                                        candidate the estimator could see (evidence "visible")
    search/scores/oracle                points: the true mean of every candidate the oracle ranker measured
    search/estimate_vs_measured/plot    Points2D (predicted gain, measured gain) over the current, per visible
                                        candidate measured on all seeds; the diagonal and the zero lines; a
                                        transform maps them onto the frame (and +y up)
    search/estimate_vs_measured/frame   axes, ticks, axis titles and legend, in the view's units (`_scatter`)
    search/neighbourhood/predictions    BarChart: the visible candidates' predicted gains, the largest 2 x top-k,
                                        at x = rank (empty in an iteration without visible candidates)
    search/neighbourhood/ess            BarChart: their effective sample sizes, same ranks (when all are given)
    search/neighbourhood/ranking        TextDocument: the charts' legend: rank, candidate, predicted gain, ESS,
                                        raced slot
    search/estimate_error               Scalars: predicted gain - measured gain, per point of the scatter
    search/log                          TextLog: start, the population race, evidence and the raced slots,
                                        measurements, drops, decisions (ACCEPTED / no move) and why, restarts,
                                        test scores, end or pause
    search/current                      TextDocument: the current FSM
    search/result                       TextDocument: best and start FSM, mean on the search seeds next to the
                                        mean on fresh test seeds (the gap is the selection bias); at the end
                                        or at a --time-limit pause
    search/accepted/<k>/...             one replayed run of the k-th current FSM (0: the start, i.e. the
                                        initial FSM or the winner of the population race), as `record_run`
                                        logs it, on its own timelines accepted_<k>_step / _time and on
                                        `replay_step`, shared by all replays (pick it to play any tab); its
                                        last step also at 0 on `simulations` / `iteration`, so its tab shows
                                        it next to the search views wherever the time cursor is

A current FSM is the start, each move (an improvement or a sideways move to an equal mean) and each
restart. The replays simulate the FSM once more with `record_poses=True` on the search's first seed,
in this process: one extra run per current FSM, never fed back to the search.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from viz.blueprints import search_blueprint
from viz.plots import SCATTER_BOUNDS, log_framed_scatter
from viz.run import Timelines, record_run

if TYPE_CHECKING:
    import rerun as rr

REPLAY_TIMELINE = "replay_step"  # shared by every replayed run
Simulate = Callable[..., Any]  # sim.simulate's signature: (fsm, mission, seed, *, steps, robots, record_poses)
_OLD, _NEW = (110, 150, 200), (255, 140, 0)


def _track_record(event: dict[str, Any]) -> str:
    """The ranker's Spearman in this search (optimizer.SearchResult), a paragraph; empty without one."""
    n = event.get("ranker_candidates", 0)
    if not n:
        return ""
    rho = event.get("ranker_spearman")
    return (f"Ranker track record: Spearman {'undefined' if rho is None else f'{rho:+.2f}'} between the predicted "
            f"and the first-stage measured gain of the {n} candidates it put in the race (0: no better than a "
            f"random order).\n\n")


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.6g}"


def _canon(fsm_text: str) -> str:
    """FSM text without a leading `--fsm-config ID`, single-spaced (events log both forms)."""
    tokens = fsm_text.split()
    if tokens[:1] == ["--fsm-config"]:
        tokens = tokens[2:]
    return " ".join(tokens)


def _ranking(iteration: int, candidates: list[dict[str, Any]], ranked: list[dict[str, Any]], top: int,
             chosen: list[int], slots: list[str]) -> str:
    """The bar charts' legend: the `top` visible candidates by rank with their labels, predicted gains,
    ESS and the slot each raced one got."""
    slot_of = {id(candidates[i]): slot for i, slot in zip(chosen, slots, strict=True)}
    shown = ranked[:top]
    # a list, not a table: a narrow panel wraps an item, where a table cut its last columns (names or numbers)
    rows = [f"{r}. **{float(c['delta']):+.4g}**, ESS {_fmt(c.get('ess'))}"
            + (f", raced ({slot_of[id(c)]})" if id(c) in slot_of else "") + f": {c['label']}"
            for r, c in enumerate(shown, start=1)]
    more = [f"\n... and {len(ranked) - top} more visible"] if len(ranked) > top else []
    others = [f"{candidates[i]['label']} [{slot}]" for i, slot in zip(chosen, slots, strict=True)
              if all(candidates[i] is not c for c in shown)]
    return "\n".join([f"**iteration {iteration}**: {len(ranked)} of {len(candidates)} neighbours visible to the "
                      f"estimator; the top {min(top, len(ranked))} by predicted gain over the current", "",
                      "rank. **predicted gain**, ESS, raced (slot): candidate", "", *rows, *more,
                      "", f"also raced (not visible, or not in the top): {', '.join(others) or 'none'}"])


class SearchRecorder:
    """Callable event listener that records a search; chain it with other listeners.

    `replay_accepted` re-simulates each new current FSM (start, move, restart) once with poses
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
        self.best_from_log = False  # set by the first `best` event
        self.gains: dict[str, float] = {}  # canonical FSM text -> predicted gain, this iteration's visible ones
        self.points: list[tuple[float, float, int, str]] = []  # (predicted gain, measured gain, iteration, label)
        self.tests: dict[str, float] = {}  # "start" / "best" -> mean on the fresh test seeds
        self.accepted: list[tuple[str, str]] = []  # (entity prefix, tab name) of the replayed runs
        self.accepted_fsms: list[str] = []  # their FSMs
        self.replays: list[Any] = []  # the replayed RunResults, oldest first
        self.span: tuple[float, float] | None = None  # lowest and highest score drawn in the score plot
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
            self.rec.log(f"{self.root}/scores/current", rr.Scalars(self._drawn(self.current_mean)))
        if self.best_mean is not None:
            self.rec.log(f"{self.root}/scores/best", rr.Scalars(self._drawn(self.best_mean)))

    def _drawn(self, value: float) -> float:
        """`value`, noted in the score plot's span (its y range leaves room above and below the curves)."""
        lo, hi = self.span or (value, value)
        self.span = (min(lo, value), max(hi, value))
        return value

    def _scores_range(self) -> tuple[float, float] | None:
        if self.span is None:
            return None
        lo, hi = self.span
        pad = 0.08 * (hi - lo) if hi > lo else max(abs(hi) * 0.1, 1.0)
        return lo - pad, hi + pad

    def _set_current(self, fsm_text: str, mean: float, title: str, *, may_be_best: bool = True) -> None:
        """A new current FSM; it is the best only if the search would say so (a restart never is)."""
        import rerun as rr

        self.current_mean = mean
        if not self.best_from_log and (self.best_mean is None or (may_be_best and mean > self.best_mean)):
            self.best_mean = mean  # a log from before `best` events: the best race mean of the moves
        self._scores()
        self.rec.log(f"{self.root}/current", rr.TextDocument(
            f"**{title}** (iteration {self.iteration}, {self.budget_used} simulations): measured mean "
            f"**{mean:.6g}** on the {self.config.get('runs', '?')} search seeds\n\n`{fsm_text}`",
            media_type="text/markdown"))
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
        # its last step also on the search's timelines, from their start, so that its tab shows it next
        # to the search views wherever the cursor is (the tab exists all along in a finished file)
        snapshot = (("simulations", 0), ("iteration", 0))
        record_run(self.rec, fsm_text, c["mission"], run, prefix=prefix,
                   timelines=Timelines(f"accepted_{k}_step", f"accepted_{k}_time", shared_step=REPLAY_TIMELINE,
                                       snapshot=snapshot),
                   note=f"{title}: current FSM #{k} of the search, from iteration {self.iteration} "
                        f"({self.budget_used} simulations); replayed on the search's first seed. On the search's "
                        f"timelines the arena and graph show its last step; play it on timeline {REPLAY_TIMELINE} "
                        f"(all replays side by side) or accepted_{k}_step.")
        self.replays.append(run)
        self.accepted.append((prefix, f"#{k} {title}"))
        self.accepted_fsms.append(fsm_text)
        self._log(f"replayed current FSM #{k} ({title}) on seed {seed}: score {run.score:.6g}; "
                  f"timeline accepted_{k}_step", "DEBUG")
        self._blueprint()

    def _blueprint(self) -> None:
        self.rec.send_blueprint(search_blueprint(self.accepted, self.root, fsms=self.accepted_fsms,
                                                 mission=self.config.get("mission"), scatter_bounds=SCATTER_BOUNDS,
                                                 scores_range=self._scores_range()))

    # -- events -----------------------------------------------------------------------------------

    def _on_start(self, event: dict[str, Any]) -> None:
        import rerun as rr

        self.config, self.seeds = dict(event["config"]), list(event.get("seeds", []))
        c = self.config
        self._blueprint()
        self.rec.log(f"{self.root}/scores/candidates",
                     rr.SeriesPoints(names=["candidate (measured)"], colors=[_OLD], marker_sizes=[3.0]), static=True)
        self.rec.log(f"{self.root}/scores/predictions",
                     rr.SeriesPoints(names=["candidate (current + predicted gain)"], colors=[(200, 200, 200)],
                                     markers=["cross"], marker_sizes=[3.0]), static=True)
        self.rec.log(f"{self.root}/scores/oracle",
                     rr.SeriesPoints(names=["oracle (true mean, off budget)"], colors=[(120, 120, 120)],
                                     marker_sizes=[2.0]), static=True)
        # best: a wide translucent band under the thin current line, so it shows where they are equal;
        # both hold their value until the next change
        self.rec.log(f"{self.root}/scores/current", rr.SeriesLines(
            names=["current"], colors=[(60, 200, 60)], widths=[1.5], interpolation_mode="StepAfter"), static=True)
        self.rec.log(f"{self.root}/scores/best", rr.SeriesLines(
            names=["best"], colors=[(230, 60, 50, 120)], widths=[7.0], interpolation_mode="StepAfter"), static=True)
        self.rec.log(f"{self.root}/estimate_error", rr.SeriesPoints(
            names=["predicted - measured gain"], colors=[_OLD], marker_sizes=[3.0]), static=True)
        self._scatter()  # the empty frame, until a visible candidate is measured on all seeds
        start = ("the given initial FSM" if c.get("initial") else
                 f"the winner of a race among {c.get('population')} random designs")
        race = (f"raced from {c.get('race_first')} seeds (paired test, alpha {c.get('race_alpha')})"
                if c.get("race_first") else "no racing")
        self._log(f"search started: mission {c.get('mission')}, ranker {c.get('estimator')} "
                  f"(rank by {c.get('rank_by')}, {c.get('invisible_slots')} invisible slot(s) ranked by "
                  f"{c.get('invisible_ranker')}), budget {c.get('budget')} runs, {c.get('runs')} seeds per FSM, "
                  f"top-k {c.get('top_k')} {race}, {c.get('neighbours')} neighbours, start: {start}, "
                  f"{c.get('test_runs')} test seeds, seed {c.get('seed')}")

    def _on_measure(self, event: dict[str, Any]) -> None:
        import rerun as rr

        self.iteration, self.budget_used = event["iteration"], event["budget_used"]
        role, mean, label = event["role"], float(event["mean"]), event.get("label", "")
        runs = int(event.get("runs", len(event["scores"])))
        total = int(self.config.get("runs", runs))
        slot = f" [{event['slot']}]" if event.get("slot") and event["slot"] != role else ""
        replayed = f", {event['replayed']} read off the current's runs" if event.get("replayed") else ""
        self._log(f"it {self.iteration}: measured {role} {label!r}{slot}: mean {mean:.6g} over {runs}/{total} "
                  f"seeds{replayed} ({self.budget_used} runs used)", "DEBUG")
        self._time()
        if role == "initial":
            self._set_current(event["fsm"], mean, "initial")
        elif role == "candidate" and runs == total:  # a race's partial stages are in the log only
            self.rec.log(f"{self.root}/scores/candidates", rr.Scalars(self._drawn(mean)))
            gain = self.gains.get(_canon(event["fsm"]))
            if gain is not None and self.current_mean is not None:
                measured = mean - self.current_mean
                self.rec.log(f"{self.root}/scores/predictions", rr.Scalars(self._drawn(self.current_mean + gain)))
                self.rec.log(f"{self.root}/estimate_error", rr.Scalars(gain - measured))
                self.points.append((gain, measured, self.iteration, label))
                self._scatter()

    def _on_population(self, event: dict[str, Any]) -> None:
        self.budget_used = event["budget_used"]
        self._log(f"start: {event['label']!r} won the race among {event['size']} random designs "
                  f"(mean {event['mean']:.6g} over {len(event['scores'])} seeds)")
        self._set_current(event["fsm"], float(event["mean"]), "start (population winner)")

    def _on_baseline(self, event: dict[str, Any]) -> None:
        self.budget_used = event["budget_used"]
        self._log(f"new current measured again on fresh seeds (epoch {event['epoch']}): mean {event['mean']:.6g} "
                  f"(it scored {event['selected_mean']:.6g} on the seeds that selected it)")
        self.current_mean = float(event["mean"])
        self.seeds = list(event["seeds"])  # later replays run on the seeds candidates are now raced on
        self._scores()

    def _on_drop(self, event: dict[str, Any]) -> None:
        self.iteration = event["iteration"]
        slot = f" [{event['slot']}]" if event.get("slot") else ""
        self._log(f"it {self.iteration}: dropped {event['label']!r}{slot} after {event['runs']} seeds "
                  f"(mean {event['mean']:.6g}): {event['reason']}", "DEBUG")

    def _on_neighbourhood(self, event: dict[str, Any]) -> None:
        import rerun as rr

        self.iteration = event["iteration"]
        candidates, chosen = event["candidates"], event["chosen"]
        visible = [c for c in candidates if c.get("evidence") == "visible" and c.get("delta") is not None]
        # the scatter compares predictions the search ranked by; a "flat" candidate's delta is no evidence
        self.gains = {_canon(c["fsm"]): float(c["delta"]) for c in visible}
        self._time()
        ranked = sorted(visible, key=lambda c: -float(c["delta"]))
        # the bars: the contenders only (twice top-k), so that a long tail of poor predictions does not
        # flatten the differences between them, at their rank (1 = largest predicted gain)
        top = ranked[:2 * int(self.config.get("top_k", 3))]
        ranks = np.arange(len(top), dtype=np.float64) + 0.5  # a bar spans [x, x + 1]: centred on its rank
        self.rec.log(f"{self.root}/neighbourhood/predictions",
                     rr.BarChart(np.array([c["delta"] for c in top], dtype=np.float64), color=_NEW, abscissa=ranks))
        ess = [c.get("ess") for c in top]
        if all(e is not None for e in ess):  # empty too when nothing is visible
            self.rec.log(f"{self.root}/neighbourhood/ess", rr.BarChart(np.array(ess, dtype=np.float64),
                                                                        abscissa=ranks))
        self.rec.log(f"{self.root}/neighbourhood/ranking", rr.TextDocument(
            _ranking(self.iteration, candidates, ranked, len(top), chosen, event["slots"]),
            media_type="text/markdown"))
        for c in candidates:  # the oracle ranker measured every open candidate, off budget
            if c.get("truth") is not None:
                self.rec.log(f"{self.root}/scores/oracle", rr.Scalars(float(c["truth"])))
        kinds: dict[str, int] = {}
        for c in candidates:
            kinds[c.get("evidence", "?")] = kinds.get(c.get("evidence", "?"), 0) + 1
        picked = ", ".join(f"{candidates[i]['label']!r} [{slot}]"
                           for i, slot in zip(chosen, event["slots"], strict=True))
        counts = ", ".join(f"{n} {k}" for k, n in kinds.items())
        self._log(f"it {self.iteration}: {len(candidates)} neighbours ({counts}) ranked by {event['ranker']} "
                  f"({event.get('rank_by')}); raced: {picked or 'none'}")

    def _on_decision(self, event: dict[str, Any]) -> None:
        self.iteration, self.budget_used = event["iteration"], event["budget_used"]
        if event["accepted"]:
            how = "improvement" if event.get("improved") else "sideways"
            self._log(f"it {self.iteration}: ACCEPTED {event['label']!r} ({how}): {event['reason']}", "INFO")
            self._set_current(event["fsm"], float(event["mean"]),
                              f"it {self.iteration}: {event['label']}" + ("" if event.get("improved") else
                                                                          " (sideways)"))
        else:
            best = "" if event.get("label") is None else f" (best survivor {event['label']!r})"
            self._log(f"it {self.iteration}: no move{best}: {event['reason']}", "DEBUG")
            self._scores()

    def _on_restart(self, event: dict[str, Any]) -> None:
        self.iteration = event["iteration"]
        # a log from before --progress existed counted every accepted improvement
        progress = ("a new current better on fresh seeds" if self.config.get("progress", "accepted") == "fresh"
                    else "an accepted improvement")
        designs = event.get("size", 1)
        point = "a perturbed best" if designs == 1 else f"the best of {designs} perturbed bests"
        self._log(f"it {self.iteration}: no progress ({progress}) for {self.config.get('patience')} iterations; "
                  f"restart from {point} (measured {event['mean']:.6g})", "WARN")
        self._set_current(event["fsm"], float(event["mean"]), f"it {self.iteration}: restart", may_be_best=False)

    def _on_best(self, event: dict[str, Any]) -> None:
        self.best_from_log = True  # the search says which FSM it would return: no need to guess from the moves
        self.best_mean = float(event["mean"])
        self._scores()

    def _on_finalists(self, event: dict[str, Any]) -> None:
        self.budget_used = event["budget_used"]
        means = ", ".join(f"{m:.4g} (was {e:.4g})" for m, e in zip(event["means"], event["earlier_means"],
                                                                    strict=True))
        self._log(f"finalists, the best currents and the start, on {len(event['seeds'])} new seeds: {means}; "
                  f"the best there is returned ({event['mean']:.6g})")
        self._scores()

    def _on_test(self, event: dict[str, Any]) -> None:
        self.tests[event["which"]] = float(event["mean"])
        self._log(f"test: the {event['which']} FSM scores {event['mean']:.6g} on {len(event['scores'])} fresh seeds")

    def _on_paused(self, event: dict[str, Any]) -> None:
        self.budget_used = event["budget_used"]
        for test in event.get("tests", []):
            self._on_test(test)
        self._log(f"paused by the time limit after {event['budget_used']} runs: best {event['best_mean']:.6g} on "
                  f"the search seeds, {_fmt(event['best_test_mean'])} on fresh test seeds; resume to continue", "WARN")
        self._scores()
        self._result(event, "paused by the time limit; resume to continue")

    def _on_end(self, event: dict[str, Any]) -> None:
        self.budget_used = event["budget_used"]
        self._blueprint()  # the score plot's final y range
        self._log(f"search ended ({event['reason']}): best {event['best_mean']:.6g} on the search seeds, "
                  f"{_fmt(event['best_test_mean'])} on fresh test seeds; {event['iterations']} iterations, "
                  f"{event['accepted']} improvements, {event['budget_used']} runs "
                  f"(+{event.get('test_runs_used', 0)} test runs)")
        self._scores()
        self._result(event, f"stopped: {event['reason']}")

    def _result(self, event: dict[str, Any], status: str) -> None:
        """The best and the start: mean on the search seeds next to the mean on fresh test seeds."""
        import rerun as rr

        c = self.config
        self._time()
        self.rec.log(f"{self.root}/result", rr.TextDocument(
            f"**best FSM** ({status}; {event['iterations']} iterations, {event['accepted']} improvements, "
            f"{event['budget_used']} runs + {event.get('test_runs_used', 0)} test runs)\n\n"
            f"| | {c.get('runs', '?')} search seeds | {c.get('test_runs', '?')} fresh test seeds |\n|---|---|---|\n"
            f"| best | {event['best_mean']:.6g} | {_fmt(event['best_test_mean'])} |\n"
            f"| start | {event['start_mean']:.6g} | {_fmt(event['start_test_mean'])} |\n\n"
            f"The gap between the columns is the selection bias: the search seeds chose the FSM.\n\n"
            f"{_track_record(event)}"
            f"best: `{event['best_fsm']}`\n\nstart: `{event['start_fsm']}`", media_type="text/markdown"))

    # -- the estimate-vs-measured scatter ---------------------------------------------------------

    def _scatter(self) -> None:
        """Every point so far as (predicted gain, measured gain) over the current, this iteration's
        highlighted, in a fixed frame with the diagonal predicted = measured (`viz.plots`)."""
        xy = np.array([(e, m) for e, m, _, _ in self.points], dtype=np.float64)
        log_framed_scatter(self.rec, f"{self.root}/estimate_vs_measured", xy,
                           colours=[_NEW if it == self.iteration else _OLD for _, _, it, _ in self.points],
                           labels=[f"it {it}: {label}" for _, _, it, label in self.points],
                           x_title="predicted gain over the current", y_title="measured gain over the current",
                           legend=[("this iteration", _NEW), ("earlier iterations", _OLD)], zero_lines=True,
                           empty="no visible candidate raced to all seeds yet:\nthe ranked picks were dropped "
                                 "early,\nor the raced ones were invisible\nto the estimator")
