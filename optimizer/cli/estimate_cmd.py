"""`pfsm estimate`: predict target FSMs' mean scores from a behaviour FSM's traces (off-policy)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from estimators import Neighbourhood, Prediction, list_estimators
from optimizer.cli._common import console, err_console, parse_key_value, print_json, read_fsm_file
from sim.errors import FSMError, PfsmError
from sim.fsm import FSM, Variant, emit_fsm, parse_fsm, remove_state
from sim.trace import TraceSet, load_traces


def _read_targets(texts: list[str], file: Path | None) -> list[tuple[str, FSM]]:
    items = []
    for k, text in enumerate(texts):
        try:
            items.append((f"target {k + 1}", parse_fsm(text)))
        except FSMError as exc:
            raise FSMError(f"target {k + 1}: {exc}") from None
    if file is not None:
        items += read_fsm_file(file)
    return [(fsm.id if fsm.id is not None else where, fsm) for where, fsm in items]


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else x


def _prediction_dict(p: Prediction) -> dict[str, Any]:
    return {"value": _finite(p.value), "ess": _finite(p.ess),
            "interval": None if p.interval is None else [_finite(p.interval[0]), _finite(p.interval[1])],
            "extra": {k: _finite(v) for k, v in p.extra.items()}}


def _cell(p: Prediction) -> str:
    text = f"{p.value:.3g}" if abs(p.value) >= 1e5 else f"{p.value:.2f}"
    if p.interval is not None:
        text += f"\n[{p.interval[0]:.2f}, {p.interval[1]:.2f}]"
    if p.ess is not None:
        text += f" [dim](ess {p.ess:.1f})[/]"
    return text


def estimate(
    traces: Annotated[Path | None, typer.Option("--traces", help="A pfsm .npz trace file or an AutoMoDe "
                                                "history (.txt or .gz) of the behaviour FSM.")] = None,
    target: Annotated[list[str] | None, typer.Option("--target", help="A target FSM string (repeatable; "
                                                     "it may start with --).")] = None,
    targets_file: Annotated[Path | None, typer.Option("--targets-file", help="A file with one target FSM "
                                                      "per line.")] = None,
    remove: Annotated[list[int] | None, typer.Option("--remove-state", help="Also score the behaviour with "
                                                     "state K removed (repeatable).")] = None,
    estimator: Annotated[list[str] | None, typer.Option("--estimator", "-e", help="Estimator name "
                                                        "(repeatable); see --list.")] = None,
    option: Annotated[list[str] | None, typer.Option("--option", "-O", help="Estimator option KEY=VALUE "
                                                     "(repeatable), given to the estimators that take it.")]
    = None,
    ci: Annotated[bool, typer.Option("--ci", help="Bootstrap intervals over whole runs.")] = False,
    n_boot: Annotated[int, typer.Option("--n-boot", help="Bootstrap resamples.")] = 200,
    seed: Annotated[int, typer.Option("--seed", "-s", help="Bootstrap seed.")] = 0,
    mission: Annotated[str | None, typer.Option("--mission", "-m", help="Mission of an AutoMoDe history "
                                                "(default foraging).")] = None,
    allow_partial: Annotated[bool, typer.Option("--allow-partial", help="Accept an AutoMoDe history shorter "
                                                "than ARGoS declared.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
    list_only: Annotated[bool, typer.Option("--list", help="List the estimators and their options.")] = False,
) -> None:
    """Predict each target FSM's mean score from the behaviour's traces, with one or more estimators."""
    infos = {d["name"]: d for d in list_estimators()}
    if list_only:
        _print_estimators(infos, as_json)
        return
    if traces is None:
        raise PfsmError("missing --traces FILE (a pfsm .npz file or an AutoMoDe history)")
    names = estimator or ["dwis"]
    for name in names:
        if name not in infos:
            raise PfsmError(f"--estimator {name!r}: unknown; known: {', '.join(infos)}")
    options = dict(parse_key_value(o) for o in option or [])
    for key in options:
        if not any(key in infos[n]["options"] or key in infos[n]["common_options"] for n in names):
            raise PfsmError(f"--option {key}: none of the estimators {', '.join(names)} takes it")
    with err_console.status("loading traces"):
        kwargs = {"allow_partial": True} if allow_partial else {}
        data: TraceSet = load_traces(traces, mission=mission, **kwargs)
    behaviour = parse_fsm(data.fsm, max_states=None)
    targets: list[FSM | Variant] = []
    labels: list[str] = []
    for label, fsm in _read_targets(target or [], targets_file):
        if fsm.n_states != behaviour.n_states:
            raise PfsmError(f"target {label} has {fsm.n_states} states, the behaviour {behaviour.n_states}: "
                            "give state removals with --remove-state K")
        targets.append(fsm)
        labels.append(label)
    for k in remove or []:
        targets.append(remove_state(behaviour, k))
        labels.append(f"remove state {k}")
    if not targets:
        raise PfsmError("no target: give --target TEXT, --targets-file FILE or --remove-state K")
    nb = Neighbourhood(behaviour, targets, data)
    results: dict[str, list[Prediction]] = {}
    with err_console.status("estimating"):
        for name in names:
            own = {k: v for k, v in options.items()
                   if k in infos[name]["options"] or k in infos[name]["common_options"]}
            results[name] = nb.estimate(name, **own, ci=ci, n_boot=n_boot, seed=seed)
    if as_json:
        print_json({
            "traces": str(traces), "behaviour": emit_fsm(behaviour), "mission": data.mission,
            "runs": data.runs, "robots": data.robots, "steps": data.steps, "mean_score": data.mean_score,
            "estimators": names, "options": options,
            "targets": [{"label": labels[k], "fsm": emit_fsm(t.fsm if isinstance(t, Variant) else t),
                         "predictions": {n: _prediction_dict(results[n][k]) for n in names}}
                        for k, t in enumerate(targets)],
        })
        return
    table = Table(title=f"{data.runs} run(s) x {data.robots} robots x {data.steps} steps of the behaviour "
                  f"(mean score {data.mean_score:.2f}, mission {data.mission})", title_justify="left")
    table.add_column("target", overflow="fold")
    for name in names:
        table.add_column(name, justify="right")
    for k in range(len(targets)):
        table.add_row(labels[k], *(_cell(results[n][k]) for n in names), end_section=ci)
    console.print(table)
    for label, t in zip(labels, targets, strict=True):
        console.print(f"[bold]{label}[/]: {emit_fsm(t.fsm if isinstance(t, Variant) else t, with_id=False)}",
                      highlight=False, soft_wrap=True)


def _print_estimators(infos: dict[str, dict], as_json: bool) -> None:
    if as_json:
        print_json(list(infos.values()))
        return
    table = Table(title="estimators", title_justify="left")
    for column in ("name", "description", "options"):
        table.add_column(column, overflow="fold")
    for d in infos.values():
        table.add_row(d["name"], d["description"], ", ".join(f"{k}={v!r}" for k, v in d["options"].items()))
    console.print(table)
    common = next(iter(infos.values()))["common_options"]
    console.print("common options: " + ", ".join(f"{k}={v!r}" for k, v in common.items()), highlight=False)


def register(app: typer.Typer) -> None:
    app.command("estimate")(estimate)
