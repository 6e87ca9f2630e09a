"""`pfsm search`: the local-search design loop, with live progress, checkpoints and resume."""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from optimizer.cli._common import console, err_console, parse_key_value, print_json
from optimizer.cli._viz import SEARCH_APPLICATION_ID, ConnectOption, RrdOption, SpawnOption, chain, cli_recording
from optimizer.search import SearchConfig, read_config, search
from sim.errors import PfsmError

_CONFIG_FIELDS = {f.name for f in dataclasses.fields(SearchConfig)}


@contextlib.contextmanager
def make_executor(workers: int, scheduler: str | None):
    """None (serial) for one worker, a process pool for several, a Dask cluster's executor for --scheduler."""
    if scheduler is not None:
        try:
            from distributed import Client
        except ImportError:
            raise PfsmError("--scheduler needs Dask: pip install 'pfsm[dask]'") from None
        try:
            client = Client(scheduler, timeout=10)
        except OSError as exc:
            raise PfsmError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        try:
            yield client.get_executor()
        finally:
            client.close()
    elif workers > 1:
        # forkserver: workers start from a clean process, safe with the progress display's threads
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("forkserver")) as pool:
            yield pool
    elif workers < 1:
        raise PfsmError(f"--workers must be at least 1, got {workers}")
    else:
        yield None


class _LiveProgress:
    """Budget bar and a status line (iteration, best score, last acceptance) fed by the search's events."""

    def __init__(self, progress: Progress, budget: int) -> None:
        self.progress = progress
        self.task = progress.add_task("budget", total=budget, status="starting")
        self.iteration, self.best, self.last = 0, None, "none yet"

    def __call__(self, event: dict[str, Any]) -> None:
        kind = event["event"]
        if kind == "measure":
            if event["role"] != "oracle":
                self.best = event["mean"] if self.best is None else max(self.best, event["mean"])
            self.progress.update(self.task, completed=event["budget_used"])
        elif kind == "neighbourhood":
            self.iteration = event["iteration"]
        elif kind == "decision" and event["accepted"]:
            self.last = f"it {event['iteration']}: {event['label']} ({event['mean']:.4g})"
        best = "-" if self.best is None else f"{self.best:.4g}"
        self.progress.update(self.task, status=f"iteration {self.iteration} | best {best} | accepted: {self.last}")


def search_command(
    ctx: typer.Context,
    mission: Annotated[str, typer.Option(help="Mission name: aggregation, foraging, shelter.")] = "foraging",
    budget: Annotated[int, typer.Option(help="Total simulation runs, the initial FSM's included.")] = 300,
    top_k: Annotated[int, typer.Option("--top-k", help="Candidates simulated per iteration.")] = 3,
    neighbours: Annotated[int, typer.Option(help="Neighbourhood size per iteration.")] = 30,
    runs: Annotated[int, typer.Option(help="Runs per measured FSM (same seeds for all).")] = 30,
    estimator: Annotated[str, typer.Option(help="Estimator name, or random / all / oracle.")] = "dwis",
    rank_by: Annotated[str, typer.Option("--rank-by", help="estimate or lcb (lower bootstrap bound).")]
    = "estimate",
    seed: Annotated[int, typer.Option(help="Master seed: same seed, same search.")] = 0,
    workers: Annotated[int, typer.Option("--workers", "-j", help="Local worker processes.")] = 1,
    steps: Annotated[int, typer.Option(help="Control steps per run (0.1 s each).")] = 2500,
    robots: Annotated[int, typer.Option(help="Robots per run.")] = 20,
    option: Annotated[list[str] | None, typer.Option("--option", "-o", help="Estimator option KEY=VALUE "
                                                     "(repeat), e.g. -o gamma=0.95")] = None,
    mix: Annotated[str, typer.Option(help="Mutation operator mix: all, kuckling, thesis-params, thesis-removal.")]
    = "all",
    max_states: Annotated[int, typer.Option("--max-states", help="Most states a design may have.")] = 4,
    patience: Annotated[int, typer.Option(help="Stop (or restart) after this many iterations without improvement; "
                                               "0: never.")] = 0,
    restart: Annotated[bool, typer.Option(help="Restart from a perturbed best instead of stopping.")] = False,
    initial: Annotated[str | None, typer.Option(help="Initial FSM (AutoMoDe string); default: a random one.")]
    = None,
    out: Annotated[Path | None, typer.Option(help="Run directory (event log, traces); default runs/search-SEED.")]
    = None,
    config: Annotated[Path | None, typer.Option(help="TOML file of options (command-line options win).")] = None,
    resume: Annotated[Path | None, typer.Option(help="Continue the search in this run directory.")] = None,
    scheduler: Annotated[str | None, typer.Option(help="Dask scheduler address, e.g. tcp://host:8786.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
    rrd: RrdOption = None,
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
        out_dir = out or Path("runs") / f"search-{cfg.mission}-{cfg.seed}"
    progress = Progress(TextColumn("[bold]budget"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                        TextColumn("{task.fields[status]}"), console=err_console, transient=as_json)
    try:
        with cli_recording(rrd, spawn, connect, f"pfsm search {cfg.mission} seed {cfg.seed}",
                          SEARCH_APPLICATION_ID) as rec, \
                make_executor(workers, scheduler) as executor, progress:
            listener = _LiveProgress(progress, cfg.budget)
            if rec is not None:  # rerun is imported only here
                from viz import SearchRecorder

                listener = chain(listener, SearchRecorder(rec, strict=False))
            result = search(cfg, out_dir, executor=executor, on_event=listener)
    except KeyboardInterrupt:
        err_console.print(f"interrupted: every completed run is saved; resume with: pfsm search --resume {out_dir}",
                          soft_wrap=True, highlight=False)
        raise typer.Exit(130) from None
    summary = {**dataclasses.asdict(result), "out": str(out_dir), "mission": cfg.mission}
    if as_json:
        print_json(summary)
        return
    console.print(f"[bold]best FSM[/] ({cfg.mission}, measured mean {result.best_mean:.4g} over {cfg.runs} runs):")
    console.print(result.best_fsm, highlight=False, soft_wrap=True)
    console.print(f"budget used {result.budget_used}/{cfg.budget} runs, {result.iterations} iterations, "
                  f"{result.accepted} accepted, ranker {result.estimator}; stopped: {result.reason}; "
                  f"log in {out_dir}/events.jsonl", highlight=False)


def register(app: typer.Typer) -> None:
    app.command("search")(search_command)

