"""Replicated local-search analyses: p_3(30) over more neighbourhoods, and the best ranking chosen on
one replicate and checked on the others (issue 10).

A local-search report (`docs/results/local-search-<mission>/`) draws one neighbourhood of 30 per base.
A replicate (`thesis_experiments.py ... --seed 1 --out docs/results/local-search-<mission>-seed1`) draws
fresh neighbourhoods of the same bases and measures everything again on fresh seeds. This script reads
the replicates' results.csv (no simulation) and reports, for every estimator, p_3(30)'s share of the
way from the random ranking to the perfect one, per replicate and pooled, with 95% bootstrap intervals
over the neighbourhoods. The best of 13 estimators on the same data leans high, so the honest test of
"the best" is the held-out one: picked on the first replicate, measured on the others.

    .venv/bin/python benchmarks/analyses/p_k_replicates.py --mission foraging

Writes benchmarks/results/p_k_replicates_<mission>.txt.
"""

from __future__ import annotations

import argparse
import datetime
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]  # the repository: this file is benchmarks/analyses/
sys.path.insert(0, str(ROOT))

from benchmarks import thesis_experiments as te  # noqa: E402
from sim.errors import PfsmError  # noqa: E402

K = 3
#: rankings fixed before some replicates existed: name -> the first replicate it had not seen. The operator rankings
#: (thesis_experiments.OPERATOR_RANKINGS) were chosen on 2026-12-23 from replicates 0 and 1 of each mission, among
#: about 40 variants (a support penalty, medians, dawis forms), before replicate 2 was simulated
PREREGISTERED = {"dwis+op": 2, "dawis+op": 2}


def replicate_dirs(mission: str) -> list[Path]:
    """The committed local-search report of `mission` and its replicates (-seed1, -seed2, ...), in order."""
    first = ROOT / "docs/results" / f"local-search-{mission}"
    more = sorted(first.parent.glob(f"{first.name}-seed*"), key=lambda p: int(p.name.rsplit("seed", 1)[1]))
    return [first, *more]


def load(dirs: list[Path]) -> list[list[dict]]:
    """Each replicate's rows, the base labels made unique per replicate (a neighbourhood is a (base, replicate))."""
    out = []
    for i, d in enumerate(dirs):
        path = d / "results.csv"
        if not path.is_file():
            raise PfsmError(f"{path} does not exist: run the local-search experiment into {d} first")
        rows = te.read_csv(path)
        if {r["kind"] for r in rows} != {"neighbourhood"}:
            raise PfsmError(f"{path} is not a local-search experiment's results")
        out.append([{**r, "base": f"{r['base']}@{i}", "base_name": r["base"]} for r in rows])
    return out


def p3(rows: list[dict]) -> list[dict[str, list[float]]]:
    """Every ranking's p_3 per neighbourhood (`te.p_k_by_neighbourhood` at k = K alone): what `shares` and
    `paired_difference` read, computed once per set of rows."""
    return te.p_k_by_neighbourhood(rows, (K,))


def shares(per: list[dict[str, list[float]]], names: Sequence[str] = te.RANKINGS,
           ) -> dict[str, tuple[float, tuple[float, float]]]:
    """Each ranking's (of `names`, all of which `per` holds, with random and perfect) p_3 share of the way
    from random to perfect, and its 95% bootstrap interval over neighbourhoods, from `p3`'s output."""
    table = te.p_k_summary(per, (*dict.fromkeys(("random", "perfect", *names)),))  # its only k is K
    return {n: (te.way_to_perfect(table, n, 1), te.share_interval(per, n)) for n in names}


def paired_difference(per: list[dict[str, list[float]]], a: str, b: str) -> tuple[float, tuple[float, float]]:
    """Share of `a` less share of `b` (points of the way from random to perfect, as fractions), and its 95%
    bootstrap interval, the neighbourhoods resampled together for both: two rankings compared (`p3`'s output)."""
    quads = np.array([[d[n][0] for n in ("random", "perfect", a, b)] for d in per])

    def difference(x: np.ndarray) -> float:
        rnd, best, pa, pb = x.mean(axis=0)
        return (pb - pa) / (rnd - best) if rnd != best else math.nan

    return difference(quads), te.group_bootstrap_interval(quads, difference)


VERDICTS = {"met": "met", "met, not resolved": "met on these neighbourhoods, not resolved (the interval reaches below)",
            "not resolved": "not resolved (the interval holds the target)",
            "missed": "missed (the interval lies below)"}


def verdict(value: float, interval: tuple[float, float]) -> str:
    return VERDICTS[te.resolution(value, interval, te.P3_TARGET)]


def cell(value: float, interval: tuple[float, float]) -> str:
    return f"{te.fmt(100 * value, 0):>5} % {te._interval(interval, 100, 0):<11}"


HARM_Z = 3  # a target is clearly harmful when its measured mean lies this many standard errors below the base's
SIGN_ESTIMATORS = ("dwis", "rdwis", "dawis", "pdis")  # the D_WIS family and plain per-decision IS


def seen_by_is(rows: list[dict]) -> list[dict]:
    """The rows whose targets importance sampling sees (`thesis_experiments.invisible_to_is` false)."""
    return [r for r, hidden in zip(rows, te.invisible_to_is(rows), strict=True) if not hidden]


def clearly_harmful(rows: list[dict]) -> list[dict]:
    """The rows measured below their base's mean by more than HARM_Z of the target's standard errors."""
    return [r for r in rows if r["measured_mean"] < r["base_mean"] - HARM_Z * r["measured_se"]]


def false_gains(rows: list[dict], estimator: str) -> tuple[float, int]:
    """(share of the clearly harmful targets importance sampling sees that `estimator` predicts as gains, their
    count): `clearly_harmful`, predicted above the base's mean. A ranker's top k is where such errors land."""
    harmful = clearly_harmful(seen_by_is(rows))
    gains = sum(r[f"{estimator}_pred"] > r["base_mean"] for r in harmful)
    return (gains / len(harmful) if harmful else math.nan), len(harmful)


#: rankings without reward information (added 2026-12-24, after benchmarks/analyses/dwis_time_confound.py found D_WIS's
#: predicted gains tracking how far a target's weights move from the base's): each puts the targets importance
#: sampling sees above the others (at the base's mean), and orders them by -> the column named (None: all tied)
UNINFORMED = {"visible-first": None, "closest-first": "dwis_ess", "dwis-visible-first": "dwis_pred"}


def with_uninformed(rows: list[dict]) -> list[dict]:
    """`rows` with a <name>_pred column per ranking of UNINFORMED (`thesis_experiments.p_k_by_neighbourhood`'s
    `extra` reads them): the base's mean where IS sees nothing, else the base's mean raised by a hair, plus the
    ordering column scaled so small that the order never reaches the next target's level."""
    out = []
    for r, hidden in zip(rows, te.invisible_to_is(rows), strict=True):
        cols = {}
        for name, key in UNINFORMED.items():
            order = 0.0 if key is None or not np.isfinite(r[key]) else r[key]
            cols[f"{name}_pred"] = r["base_mean"] if hidden else r["base_mean"] * (1 + 1e-3) + 1e-12 * order
        out.append({**r, **cols})
    return out


def gap_cell(per: list[dict[str, list[float]]], a: str, b: str = "dwis") -> str:
    gap = paired_difference(per, a, b)
    return (f"{te.fmt(100 * gap[0], 0)} points {te._interval(gap[1], 100, 0)}"
            + (" (apart)" if gap[1][0] > 0 or gap[1][1] < 0 else " (not apart)"))


def report(mission: str, dirs: list[Path]) -> str:
    replicates = load(dirs)
    pooled = [r for rows in replicates for r in rows]
    n = [len({r["base"] for r in rows}) for rows in replicates]
    lines = [f"p_3(30) over replicated local-search analyses, {mission} ({datetime.date.today()}; "
             f"benchmarks/analyses/p_k_replicates.py, from the committed results.csv, no simulation)", "",
             "Replicates: " + "; ".join(f"{d.name} ({k} neighbourhoods)" for d, k in zip(dirs, n, strict=True)),
             f"Cells: share of the way from the random ranking to the perfect one of the mean p_3, in %, with its "
             f"95% percentile-bootstrap interval over neighbourhoods. Target: at least {te.P3_TARGET:.0%}.", ""]
    header = f"{'estimator':<9} " + " ".join(f"{'replicate ' + str(i):<19}" for i in range(len(dirs))) + " pooled"
    lines += [header, "-" * len(header)]
    ranked = (*te.ESTIMATORS, *te.OPERATOR_RANKINGS)
    pooled_per = p3(pooled)
    each, pooled_all = [shares(p3(rows)) for rows in replicates], shares(pooled_per)
    for e in ranked:
        lines.append(f"{e:<9} " + " ".join(f"{cell(*s[e]):<19}" for s in each) + " " + cell(*pooled_all[e])
                     + ("  (cross-fitted over bases: thesis_experiments.OPERATOR_RANKINGS)" if e in te.OPERATOR_RANKINGS
                        else ""))
    lines.append(f"{'visible':<9} " + " ".join(f"{cell(*s['visible']):<19}" for s in each) + " "
                 + cell(*pooled_all["visible"]) + "  (the IS-visible oracle, not an estimator)")
    table = te.p_k_summary(pooled_per)
    random_p3, way = table["random"][0][0], te.p_k_ceiling(pooled, K)[3]
    hidden = te.best_invisible(pooled)
    lines += ["", f"Pooled over {sum(n)} neighbourhoods: mean p_3 of the random ranking {random_p3:.3f}, "
              f"of the perfect one {table['perfect'][0][0]:.3f}; an oracle of the true means, measured with the "
              f"targets' noise (`estimators.p_k_noise_ceiling`), goes {100 * way:.0f} % of the way. The IS-visible "
              f"oracle ranks the targets importance sampling sees by their measured means and the others at the "
              f"base's mean (it knows the measured means, as the perfect ranking does); the best neighbour is "
              f"invisible in {hidden[0]} of {hidden[1]} neighbourhoods."]
    dwis = pooled_all["dwis"]
    lines.append(f"- dwis, the search's ranker (fixed before these data), pooled: {cell(*dwis).strip()}: "
                 f"{verdict(*dwis)}.")
    for a in ("dawis", *te.OPERATOR_RANKINGS):
        lines.append(f"- {a} less dwis, paired over the pooled neighbourhoods: {gap_cell(pooled_per, a)}.")
    for name, first_unseen in PREREGISTERED.items():
        unseen = [r for rows in replicates[first_unseen:] for r in rows]
        if not unseen:
            lines.append(f"- Preregistered {name}: no replicate from {first_unseen} on yet, so no held-out test.")
            continue
        unseen_per = p3(unseen)
        held_out = shares(unseen_per)
        held = held_out[name]
        lines.append(f"- Preregistered {name}, held out (fixed before replicate {first_unseen}; replicates "
                     f"{first_unseen}..{len(replicates) - 1}, {len({r['base'] for r in unseen})} neighbourhoods, "
                     f"cross-fitted over their bases only): {cell(*held).strip()}: {verdict(*held)}; dwis there "
                     f"{cell(*held_out['dwis']).strip()}; {name} less dwis, paired: {gap_cell(unseen_per, name)}.")
    uninformed = te.p_k_by_neighbourhood(with_uninformed(pooled), (K,), extra=tuple(UNINFORMED))
    share = {n: cell(*paired_difference(uninformed, n, "random")).strip() for n in UNINFORMED}
    lines.append(f"- The targets importance sampling sees first, the others at the base's mean (`UNINFORMED`), pooled: "
                 f"in a random order (no reward information) {share['visible-first']}; the closest to the base first "
                 f"(the largest dwis ESS; no reward information) {share['closest-first']}; in dwis's order "
                 f"{share['dwis-visible-first']}. Paired against closest-first: dwis-visible-first "
                 f"{gap_cell(uninformed, 'dwis-visible-first', 'closest-first')}, dwis "
                 f"{gap_cell(uninformed, 'dwis', 'closest-first')}.")
    harm = {e: false_gains(pooled, e) for e in SIGN_ESTIMATORS}
    lines.append(f"- Clearly harmful targets predicted as gains (visible to IS, measured more than {HARM_Z} standard "
                 f"errors below the base, {harm['dwis'][1]} pooled): "
                 + ", ".join(f"{e} {te.fmt(100 * v, 0)} %" for e, (v, _) in harm.items()) + ".")
    if len(replicates) > 1:
        first = {e: each[0][e][0] for e in te.ESTIMATORS if not math.isnan(each[0][e][0])}
        chosen = max(first, key=first.get)
        rest = [r for rows in replicates[1:] for r in rows]
        held = shares(p3(rest))[chosen]
        lines.append(f"- Held out: {chosen}, the best on replicate 0 ({100 * first[chosen]:.0f} %), on the other "
                     f"replicates' {sum(n[1:])} neighbourhoods: {cell(*held).strip()}: {verdict(*held)}.")
    defined = {e: pooled_all[e] for e in te.ESTIMATORS if not math.isnan(pooled_all[e][0])}
    best = max(defined, key=lambda e: defined[e][0])
    lines.append(f"- Best pooled (picked from {len(te.ESTIMATORS)} on these data, so it leans high): {best} "
                 f"{cell(*defined[best]).strip()}: {verdict(*defined[best])}.")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mission", choices=te.MISSIONS, required=True)
    ap.add_argument("--out", type=Path, help="default: benchmarks/results/p_k_replicates_<mission>.txt")
    args = ap.parse_args(argv)
    out = args.out or ROOT / "benchmarks/results" / f"p_k_replicates_{args.mission}.txt"
    text = report(args.mission, replicate_dirs(args.mission))
    out.write_text(text)
    print(text, end="")
    return out


if __name__ == "__main__":
    try:
        main()
    except PfsmError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
