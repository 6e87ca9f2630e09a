"""`pfsm search`: the local-search design loop, with live progress, checkpoints and resume."""

from __future__ import annotations

import dataclasses
import shutil
import sys
from collections.abc import Callable
from concurrent.futures import Executor
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

from optimizer.cli._common import (
    MISSION_HELP,
    STEPS_HELP,
    console,
    err_console,
    make_executor,
    parse_key_value,
    print_json,
)
from optimizer.cli._viz import SEARCH_APPLICATION_ID, ConnectOption, SpawnOption, cli_recording
from optimizer.config import SearchConfig, fresh_seeds
from optimizer.event_log import chain, read_config
from optimizer.executors import default_workers
from optimizer.loop import search
from optimizer.mutations import MIXES
from sim.errors import FSMError, PfsmError
from sim.fsm import FSM, emit_fsm, parse_fsm
from sim.missions import get_mission

_CONFIG_FIELDS = {f.name for f in dataclasses.fields(SearchConfig)}
_D = {f.name: f.default for f in dataclasses.fields(SearchConfig)}  # the CLI's defaults are the config's
# help panels: the first (unnamed) one holds what a user needs first; the loop's knobs are grouped below it
LOOP, RANKING, REPLAY, SIMULATION, REPORT = "Loop", "Ranking", "Replay", "Simulation", "Report"


class _RunsPerSecond(ProgressColumn):
    """Simulation runs per second (rich's own estimate over the last samples)."""

    def render(self, task: Task) -> Text:
        return Text("-- runs/s" if task.speed is None else f"{task.speed:.2f} runs/s", style="progress.data.speed")


class _LiveProgress:
    """Budget bar (runs/s, ETA) and a status line (iteration, current and best score, last move) fed by events."""

    def __init__(self, progress: Progress, budget: int, score: Callable[[float], float]) -> None:
        self.progress = progress
        self.score = score  # the mission's printed score from pfsm's objective
        self.task = progress.add_task("budget", total=budget, status="starting")
        self.iteration, self.current, self.best, self.last = 0, None, None, "none yet"

    def __call__(self, event: dict[str, Any]) -> None:
        kind = event["event"]
        if "budget_used" in event and kind not in ("end", "paused"):
            self.progress.update(self.task, completed=event["budget_used"])
        if kind == "measure" and event["role"] == "initial":
            self.current = event["mean"]
        elif kind in ("population", "restart", "baseline"):  # a baseline: the new current on fresh seeds
            self.current = event["mean"]
        elif kind == "best":  # what the search would return now
            self.best = event["mean"]
        elif kind == "neighbourhood":
            self.iteration = event["iteration"]
        elif kind == "decision" and event["accepted"]:
            self.current = event["mean"]
            self.last = f"it {event['iteration']}: {event['label']} ({self.score(event['mean']):.4g})"
        elif kind == "test":
            self.last = f"test score of the {event['which']}: {self.score(event['mean']):.4g}"
        fmt = lambda x: "-" if x is None else f"{self.score(x):.4g}"  # noqa: E731
        self.progress.update(self.task, status=f"it {self.iteration} | current {fmt(self.current)} | best "
                                               f"{fmt(self.best)} | {self.last}")


def search_command(
    ctx: typer.Context,
    mission: Annotated[str, typer.Option("--mission", "-m", help=MISSION_HELP)] = _D["mission"],
    budget: Annotated[int, typer.Option("--budget", "-b", help="Simulation runs the search may spend (the test "
                                        "runs are extra).")] = _D["budget"],
    seed: Annotated[int, typer.Option("--seed", "-s", help="Master seed: same seed, same search.")] = _D["seed"],
    workers: Annotated[int, typer.Option("--workers", "-j", help="Local worker processes (default: this machine's "
                                         "cores).", show_default=False)] = default_workers(),
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Run directory (event log, runs); default "
                                             "runs/search-MISSION-SEED.")] = None,
    rrd: Annotated[Path | None, typer.Option("--rrd", help="Write the search's rerun recording to this .rrd file "
                                             "(open it with: rerun FILE).")] = None,
    initial: Annotated[str | None, typer.Option(help="Initial FSM (AutoMoDe string); default: the winner of a "
                                                "race among --population random designs.")] = None,
    time_limit: Annotated[float | None, typer.Option("--time-limit", help="Stop after this many seconds (then "
                                                     "--resume continues).")] = None,
    config: Annotated[Path | None, typer.Option("--config", "-c", help="TOML file of options, named as the "
                                                "options with _ for - (command-line options win).")] = None,
    resume: Annotated[Path | None, typer.Option(help="Continue the search in this run directory.")] = None,
    top_k: Annotated[int, typer.Option("--top-k", help="Candidates simulated per iteration.", rich_help_panel=LOOP)]
    = _D["top_k"],
    neighbours: Annotated[int, typer.Option(help="Neighbourhood size per iteration.", rich_help_panel=LOOP)]
    = _D["neighbours"],
    runs: Annotated[int, typer.Option("--runs", "-n", help="Seeds an FSM is measured on before it can be "
                                      "accepted (same seeds for all).", rich_help_panel=LOOP)] = _D["runs"],
    race_first: Annotated[int, typer.Option("--race-first", help="Seeds of a race's first stage (then x2.5 up to "
                                            "--runs); 0: no racing.", rich_help_panel=LOOP)] = _D["race_first"],
    race_alpha: Annotated[float, typer.Option("--race-alpha", help="Level of the one-sided paired t-test that "
                                              "drops a raced candidate (0.5: as soon as it is behind).",
                                              rich_help_panel=LOOP)] = _D["race_alpha"],
    accept_alpha: Annotated[float, typer.Option("--accept-alpha", help="Level of the one-sided paired t-test a "
                                                "race winner must pass to count as an improvement (1: any higher "
                                                "mean).", rich_help_panel=LOOP)] = _D["accept_alpha"],
    population: Annotated[int, typer.Option(help="Random designs raced for the start (without --initial).",
                                            rich_help_panel=LOOP)] = _D["population"],
    sideways: Annotated[int, typer.Option(help="Most consecutive sideways moves (equal mean) off a plateau.",
                                          rich_help_panel=LOOP)] = _D["sideways"],
    patience: Annotated[int, typer.Option(help="Stop (or restart) after this many iterations without progress; "
                                               "0: never.", rich_help_panel=LOOP)] = _D["patience"],
    progress: Annotated[str, typer.Option(help="What --patience counts as progress: fresh (a new current whose "
                                               "fresh-seed mean beats every earlier one of its climb) or accepted "
                                               "(any accepted improvement).", rich_help_panel=LOOP)] = _D["progress"],
    restart: Annotated[bool, typer.Option(help="Restart from a perturbed best instead of stopping.",
                                          rich_help_panel=LOOP)] = _D["restart"],
    restart_designs: Annotated[int, typer.Option("--restart-designs", help="Perturbations of the best raced for "
                                                 "a restart point.", rich_help_panel=LOOP)] = _D["restart_designs"],
    diversify: Annotated[int, typer.Option(help="Restarts 1, 1 + N, 1 + 2N, ... start from a race among "
                                           "--population new random designs instead of perturbations of the "
                                           "best (0: never).", rich_help_panel=LOOP)] = _D["diversify"],
    rebaseline: Annotated[bool, typer.Option(help="Measure each new current again on fresh seeds (its selecting "
                                             "seeds flatter it).", rich_help_panel=LOOP)] = _D["rebaseline"],
    finalists: Annotated[int, typer.Option(help="At the end, measure this many of the best currents and the "
                                           "start on 2 x --runs new seeds and return the best there (0: the "
                                           "best fresh-seed mean).", rich_help_panel=LOOP)] = _D["finalists"],
    test_runs: Annotated[int, typer.Option("--test-runs", help="Fresh seeds for the final score of the start and "
                                           "the best (not in the budget); 0: none.", rich_help_panel=LOOP)]
    = _D["test_runs"],
    mix: Annotated[str, typer.Option(help=f"Mutation operator mix: {', '.join(MIXES)}.", rich_help_panel=LOOP)]
    = _D["mix"],
    max_states: Annotated[int, typer.Option("--max-states", help="Most states a design may have.",
                                            rich_help_panel=LOOP)] = _D["max_states"],
    estimator: Annotated[str, typer.Option("--estimator", "-e", help="Estimator name, or random / all / oracle.",
                                           rich_help_panel=RANKING)] = _D["estimator"],
    option: Annotated[list[str] | None, typer.Option("--option", "-O", help="Estimator option KEY=VALUE "
                                                     "(repeat), e.g. -O gamma=0.95", rich_help_panel=RANKING)]
    = None,
    rank_by: Annotated[str, typer.Option("--rank-by", help="Visible candidates by predicted gain over the current: "
                                         "estimate (point delta), ei (expected gain), p-improve, lcb (lower bound), "
                                         "spread (width of its interval: the changes most likely to differ); "
                                         "several joined by + take the ranked slots in turns.",
                                         rich_help_panel=RANKING)] = _D["rank_by"],
    invisible_slots: Annotated[int, typer.Option("--invisible-slots", help="Top-k slots kept for candidates the "
                                                 "estimator cannot see (behaviour changes, new states).",
                                                 rich_help_panel=RANKING)] = _D["invisible_slots"],
    invisible_ranker: Annotated[str, typer.Option("--invisible-ranker", help="random; per-operator (the slots "
                                                  "go to the operators in turn, a random candidate of each); "
                                                  "history (by their operator's mean gain on this search's races "
                                                  "so far, operators not raced yet first); or an estimator that "
                                                  "sees them (model).", rich_help_panel=RANKING)]
    = _D["invisible_ranker"],
    share_pool: Annotated[str, typer.Option("--share-pool", help="Where the --invisible-slots draw from: invisible "
                                            "(candidates the estimator cannot see) or open (at random over every "
                                            "candidate the ranked slots left).", rich_help_panel=RANKING)]
    = _D["share_pool"],
    replay: Annotated[bool, typer.Option(help="Read a candidate's run off the current's trace where it provably "
                                         "makes the same decisions (no simulation, no budget); a candidate "
                                         "that is the current on every seed is not raced.",
                                         rich_help_panel=REPLAY)] = _D["replay"],
    replay_params: Annotated[bool, typer.Option(help="With --replay, also read off the current's trace a "
                                                "candidate whose changed parameters could not act on that seed "
                                                "(same simulated module, or never used there).",
                                                rich_help_panel=REPLAY)] = _D["replay_params"],
    drop_copies: Annotated[bool, typer.Option(help="Drop a raced candidate once its runs on every seed so far are "
                                              "the current's, bit for bit.", rich_help_panel=REPLAY)]
    = _D["drop_copies"],
    steps: Annotated[int | None, typer.Option(help=STEPS_HELP, show_default=False, rich_help_panel=SIMULATION)]
    = _D["steps"],
    robots: Annotated[int, typer.Option(help="Robots per run.", rich_help_panel=SIMULATION)] = _D["robots"],
    scheduler: Annotated[str | None, typer.Option(help="Dask scheduler address, e.g. tcp://host:8786.",
                                                  rich_help_panel=SIMULATION)] = None,
    compare: Annotated[list[str] | None, typer.Option(help="Also score this FSM on the same fresh test seeds, for "
                                                      "scale (repeat; an --fsm-config ID prefix names it).",
                                                      rich_help_panel=REPORT)] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.", rich_help_panel=REPORT)]
    = False,
    spawn: SpawnOption = False,
    connect: ConnectOption = None,
) -> None:
    """Local search: rank each neighbourhood with an estimator, simulate only the top-k, keep the best."""
    if resume is not None:
        cfg, out_dir = read_config(resume), resume
    else:
        options = {name: value for name, value in ctx.params.items() if name in _CONFIG_FIELDS}
        options["estimator_options"] = dict(parse_key_value(o) for o in option or [])
        if config is not None:  # the file's values, overridden by the options given on the command line
            given = {name: value for name, value in options.items()
                     if name in ctx.params and ctx.get_parameter_source(name).name != "DEFAULT"}
            if option:
                given["estimator_options"] = options["estimator_options"]
            cfg = SearchConfig.from_toml(config, **given)
        else:
            cfg = SearchConfig.from_dict(options)
        out_dir = out or cfg.default_out_dir
    if time_limit is not None and time_limit <= 0:
        raise PfsmError(f"--time-limit must be positive, got {time_limit}")
    baselines = [_parse_compared(text) for text in compare or []]  # a bad FSM fails now, not after the search
    if baselines and not cfg.test_runs:
        raise PfsmError("--compare scores on the fresh test seeds: it needs --test-runs > 0")
    progress = Progress(TextColumn("[bold]budget"), BarColumn(), MofNCompleteColumn(), _RunsPerSecond(),
                        TextColumn("ETA"), TimeRemainingColumn(), TimeElapsedColumn(),
                        TextColumn("{task.fields[status]}"), console=err_console, transient=as_json)
    try:
        with cli_recording(rrd, spawn, connect, f"pfsm search {cfg.mission} seed {cfg.seed}",
                          SEARCH_APPLICATION_ID) as rec, \
                make_executor(workers, scheduler) as executor, progress:
            listener = _LiveProgress(progress, cfg.budget, get_mission(cfg.mission).score)
            if rec is not None:  # rerun is imported only here
                from viz import SearchRecorder

                listener = chain(listener, SearchRecorder(rec, strict=False))
            result = search(cfg, out_dir, executor=executor, on_event=listener, time_limit=time_limit)
            compared = _compare(baselines, cfg, executor)
    except KeyboardInterrupt:
        err_console.print(f"interrupted: every completed run is saved; resume with: pfsm search --resume {out_dir}",
                          soft_wrap=True, highlight=False)
        raise typer.Exit(130) from None
    from sim.argos import automode_command

    the_mission = get_mission(cfg.mission)
    argos = automode_command(result.best_fsm, cfg.mission)
    summary = {**result.logged(), "out": str(out_dir), "mission": cfg.mission, "argos_command": argos,
               "minimised": the_mission.minimise, "compared": compared}
    if as_json:  # the means are pfsm's maximised objective; "minimised" says when ARGoS's score is its negation
        print_json(summary)
        return
    score = the_mission.score
    sense = " (scores as ARGoS prints them: lower is better)" if the_mission.minimise else ""
    console.print(f"[bold]best FSM[/] ({cfg.mission}){sense}:")
    console.print(result.best_fsm, highlight=False, soft_wrap=True)
    console.print(_score_line("best ", result.best_mean, result.best_test_mean, cfg, "selection bias", score),
                  highlight=False)
    console.print(_score_line("start", result.start_mean, result.start_test_mean, cfg, "difference", score),
                  highlight=False)
    if compared:
        console.print(f"on the same {cfg.test_runs} fresh seeds: " + ", ".join(
            f"{c['label']} {score(c['test_mean']):.4g}" for c in compared), highlight=False)
    console.print(f"budget used {result.budget_used}/{cfg.budget} runs (+{result.test_runs_used} test runs; "
                  f"{result.replayed_runs} candidate runs read off the current's instead of simulated), "
                  f"{result.iterations} iterations, {result.accepted} improvements, ranker {result.estimator}; "
                  f"stopped: {result.reason}; log in {out_dir}/events.jsonl", highlight=False)
    if result.ranker_candidates:
        rho = "undefined" if result.ranker_spearman is None else f"{result.ranker_spearman:+.2f}"
        console.print(f"ranker track record: Spearman {rho} of predicted against first-stage measured gain over its "
                      f"{result.ranker_candidates} raced candidates (0: no better than a random order)",
                      highlight=False)
    if rrd is not None:
        console.print(f"recording: {_viewer()} {rrd}", highlight=False)
    console.print(f"in ARGoS: pfsm export argos -m {cfg.mission} -o {cfg.mission}.argos, then", highlight=False)
    console.print(f"  {argos}", highlight=False, soft_wrap=True)
    if result.reason == "time limit":
        console.print(f"continue with: pfsm search --resume {out_dir}", highlight=False)


def _viewer() -> str:
    """The rerun viewer to open a recording with: the one beside this Python (a virtual environment's) if there."""
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.exists() and shutil.which("rerun") != str(beside) else "rerun"


def _parse_compared(text: str) -> FSM:
    try:
        return parse_fsm(text)
    except FSMError as exc:
        raise PfsmError(f"--compare: {exc}") from None


def _compare(fsms: list[FSM], cfg: SearchConfig, executor: Executor | None) -> list[dict[str, Any]]:
    """The --compare FSMs' means on the search's fresh test seeds (pfsm's objective, as the search's means)."""
    if not fsms:
        return []
    from sim.runner import score_many

    scores = score_many(fsms, cfg.mission, fresh_seeds(cfg.test_runs), steps=cfg.steps, robots=cfg.robots,
                        executor=executor)
    return [{"label": f"FSM {fsm.id}" if fsm.id else f"compared FSM {n}", "fsm": emit_fsm(fsm, with_id=False),
             "test_mean": float(row.mean())} for n, (fsm, row) in enumerate(zip(fsms, scores, strict=True), 1)]


def _score_line(name: str, search_mean: float, test_mean: float | None, cfg: SearchConfig, gap: str,
                score: Callable[[float], float]) -> str:
    """Search-seed mean next to the fresh-seed mean, as the mission prints scores; for a selected FSM the gap is
    the selection bias."""
    line = f"{name}: {score(search_mean):.4g} on the {cfg.runs} search seeds"
    if test_mean is None:
        return line + " (no test runs)"
    return line + (f", {score(test_mean):.4g} on {cfg.test_runs} fresh test seeds "
                   f"({gap} {score(search_mean) - score(test_mean):+.3g})")


def register(app: typer.Typer) -> None:
    app.command("search")(search_command)

