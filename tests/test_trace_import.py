"""Importing AutoMoDe execution histories (automode-semantics.md section 6) into TraceSets."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest

from estimators import EstimatorError, estimate
from estimators._synthetic import simulate_synthetic
from sim.errors import TraceError
from sim.fsm import parse_fsm
from sim.trace import TraceSet, ground_class, load_automode_history, load_traces

DATA = Path(__file__).parent / "data"
HEADER = DATA / "argos_fsmlog_header_455.txt"
FULL = DATA / "argos_455_seed1_objlog.txt.gz"
SMALL_FSM = ("--nstates 3 --s0 0 --rwm0 5 --n0 2 --n0x0 0 --c0x0 0 --p0x0 0.6 --n0x1 0 --c0x1 5 --p0x1 0.1 "
             "--s1 1 --n1 1 --n1x0 1 --c1x0 3 --p1x0 3 --w1x0 2.5 --s2 2 --n2 2 --n2x0 0 --c2x0 5 --p2x0 0.2 "
             "--n2x1 0 --c2x1 2 --p2x1 0.5")
READING = {0: "0", 1: "0.5", 2: "1"}


def to_history(traces: TraceSet, *, objective: str | None = "cumulative", fsm_id: str = "7") -> str:
    """AutoMoDe's text for a TraceSet (the inverse of the importer; the test's own writer)."""
    fsm = parse_fsm(traces.fsm)
    lines = [f"--fsm-config {fsm_id} {traces.fsm}"]
    for e in range(traces.runs):
        lines += ['[INFO] Loaded library "x.so"', f"[INFO] Using random seed = {e + 1}",
                  f"[INFO] Total experiment length in clock ticks = {traces.steps}"]
        if objective == "cumulative":
            lines += [f"--t {t} --o {o:g}" for t, o in enumerate(traces.objective[e])]
        elif objective == "increment":
            lines += [f"Obj --t {t} --o {r:g}" for t, r in enumerate(traces.reward[e])]
        lines.append(f"Score {traces.scores[e]:g}")
        for i in range(traces.robots):
            for t in range(traces.steps):
                s, nxt = traces.state[e, i, t], traces.next_state[e, i, t]
                line = f"--t {t} --s{nxt} {int(fsm.states[nxt].behaviour)}"
                if nxt != s:
                    j = traces.fired[e, i, t]
                    line += f" --c{j} {j} 1 {fsm.states[s].transitions[j].p:g} --a 1"
                lines.append(line + f" --n {traces.neighbours[e, i, t]} --f {READING[traces.ground[e, i, t]]} ")
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def synth() -> TraceSet:
    return simulate_synthetic(parse_fsm(SMALL_FSM), runs=3, robots=4, steps=60, seed=9)


def assert_same(a: TraceSet, b: TraceSet) -> None:
    for name in ("state", "next_state", "checked", "fired", "neighbours", "ground", "scores", "reward",
                 "objective"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


# ---------------------------------------------------------------------------------------------
# The real fixtures


def test_header_fixture_is_a_truncated_run():
    with pytest.raises(TraceError, match=r"argos_fsmlog_header_455.txt:23: .*2 steps.*declared 2500"):
        load_automode_history(HEADER)


def test_header_fixture_imports_as_a_partial_run():
    tr = load_automode_history(HEADER, allow_partial=True)
    assert (tr.runs, tr.robots, tr.steps) == (1, 1, 2)
    assert tr.scores.tolist() == [44.0] and tr.reward is None and tr.objective is None
    assert tr.meta["fsm_id"] == "455" and tr.fsm.startswith("--fsm-config 455 --nstates 5")
    assert tr.seeds.tolist() == [1001343117]
    assert tr.state[0, 0].tolist() == [0, 0] and tr.next_state[0, 0].tolist() == [0, 1]
    assert tr.checked[0, 0].tolist() == [False, True] and tr.fired[0, 0].tolist() == [-1, 1]
    assert tr.ground[0, 0].tolist() == [1, 1] and tr.neighbours[0, 0].tolist() == [0, 0]


def test_header_fixture_without_rewards_in_the_estimators():
    tr = load_automode_history(HEADER, allow_partial=True)
    fsm = parse_fsm(tr.fsm)
    assert estimate("wis", fsm, [fsm], tr)[0].value == pytest.approx(44.0 / 5)  # state[t] visits state 0 only
    assert estimate("ois", fsm, [fsm], tr)[0].value == pytest.approx(44.0)
    with pytest.raises(EstimatorError, match="per-step rewards"):
        estimate("dwis", fsm, [fsm], tr)


def test_full_argos_run():
    tr = load_traces(FULL)
    assert (tr.runs, tr.robots, tr.steps) == (1, 20, 2500)
    assert tr.scores.tolist() == [47.0] and tr.reward.sum() == 47.0 and tr.objective[0, -1] == 47.0
    assert tr.reward.min() >= 0 and tr.mission == "foraging" and tr.seeds.tolist() == [1]
    assert tr.checked.sum() == 28547
    assert tr.meta["fired_relabelled"] == 23  # the logger quirk: the logged condition misses the state
    # robot 1: t0 initial, t1 state 0 -> 3 (condition 0, gray 0.37), t2 entry of 3, t3 3 -> 0 (condition 0)
    assert tr.state[0, 0, :5].tolist() == [0, 0, 3, 3, 0]
    assert tr.next_state[0, 0, :5].tolist() == [0, 3, 3, 0, 0]
    assert tr.checked[0, 0, :5].tolist() == [False, True, False, True, False]
    assert tr.fired[0, 0, :5].tolist() == [-1, 0, -1, 0, -1]
    assert tr.neighbours[0, 0, :5].tolist() == [2, 1, 2, 1, 4]
    fsm = parse_fsm(tr.fsm)
    targets = np.array([[t.target for t in s.transitions] + [-1] * (4 - len(s.transitions))
                                      for s in fsm.states])
    moved = tr.fired >= 0
    assert (targets[tr.state[moved], tr.fired[moved]] == tr.next_state[moved]).all()
    assert targets.shape == (5, 4)


def test_ground_classes():
    assert ground_class([0.0, 0.1, 0.11, 0.5, 0.94, 0.95, 1.0]).tolist() == [0, 0, 1, 1, 1, 2, 2]


# ---------------------------------------------------------------------------------------------
# Round trips and forms


def test_round_trip_through_history_text(synth, tmp_path):
    text = to_history(synth)
    tr = load_automode_history(text, mission="synthetic")
    assert_same(tr, synth)
    assert tr.seeds.tolist() == [1, 2, 3] and tr.meta["fired_relabelled"] == 0
    path = tmp_path / "runs.txt.gz"
    path.write_bytes(gzip.compress(text.replace("\n", "\r\n").encode()))  # CRLF, gzipped
    assert_same(load_traces(path, mission="synthetic"), synth)


def test_increment_objective_lines(synth):
    assert_same(load_automode_history(to_history(synth, objective="increment")), synth)


def test_no_objective_lines_means_no_rewards(synth):
    tr = load_automode_history(to_history(synth, objective=None))
    assert tr.reward is None and tr.objective is None
    np.testing.assert_array_equal(tr.scores, synth.scores)


def test_load_traces_reads_npz(synth, tmp_path):
    path = tmp_path / "runs.npz"
    synth.save(path)
    assert_same(load_traces(path), synth)
    with pytest.raises(TraceError, match="AutoMoDe histories only"):
        load_traces(path, allow_partial=True)


def test_relabelled_fired_index(synth):
    # a logged condition that does not lead to the logged state is replaced by one that does
    text = to_history(synth).splitlines()
    k = next(n for n, line in enumerate(text) if " --c0 0 1 0.6 " in line)
    text[k] = text[k].replace("--c0 0 1 0.6", "--c1 1 1 0.1")  # both lead to state 1: kept as logged
    tr = load_automode_history("\n".join(text))
    assert tr.meta["fired_relabelled"] == 0
    k2 = next(n for n, line in enumerate(text) if " --s0 0 --c" in line)  # a move 2 -> 0 or 1 -> 0
    text[k2] = text[k2].replace("--c0 0", "--c3 3")  # no transition 3: relabelled
    tr = load_automode_history("\n".join(text))
    assert tr.meta["fired_relabelled"] == 1


# ---------------------------------------------------------------------------------------------
# Errors: TraceError with the file and the line


def corrupt(synth, edit) -> str:
    lines = to_history(synth).splitlines()
    edit(lines)
    return "\n".join(lines) + "\n"


def robot_line(lines: list[str], t: int, nth: int = 0) -> int:
    hits = [k for k, line in enumerate(lines) if line.startswith(f"--t {t} --s")]
    return hits[nth]


def test_error_truncated_last_line(synth):
    text = to_history(synth).rstrip("\n")
    cut = text[: text.rfind(" --f")]
    n = cut.count("\n") + 1
    with pytest.raises(TraceError, match=rf"<text>:{n}: malformed robot line"):
        load_automode_history(cut)


def test_error_blocks_of_different_lengths(synth):
    def drop(lines):
        del lines[robot_line(lines, 59, 1)]  # robot 2 of run 1 loses its last step
    with pytest.raises(TraceError, match="robot block of 59 steps"):
        load_automode_history(corrupt(synth, drop))


def test_error_bad_number(synth):
    def bad(lines):
        k = robot_line(lines, 5)
        lines[k] = lines[k].replace("--f ", "--f x")
    with pytest.raises(TraceError, match=r"<text>:\d+: ground reading 'x.*' is not a number"):
        load_automode_history(corrupt(synth, bad))

    def bad_score(lines):
        k = next(n for n, line in enumerate(lines) if line.startswith("Score"))
        lines[k] = "Score forty"
    with pytest.raises(TraceError, match=r"<text>:\d+: 'forty' is not a number"):
        load_automode_history(corrupt(synth, bad_score))


def test_error_invalid_fsm(synth):
    text = to_history(synth).replace("--p0x0 0.6", "--p0x0 1.6", 1)
    with pytest.raises(TraceError, match=r"<text>:1: invalid FSM in the header: --p0x0"):
        load_automode_history(text)
    with pytest.raises(TraceError, match=r"<text>:1: expected the header"):
        load_automode_history("Score 3\n--t 0 --s0 0 --n 0 --f 0.5\n")


def test_error_step_gap_and_misplaced_lines(synth):
    def gap(lines):
        del lines[robot_line(lines, 10)]
    with pytest.raises(TraceError, match="step --t 11 where --t 10 was expected"):
        load_automode_history(corrupt(synth, gap))

    def no_score(lines):
        k = next(n for n, line in enumerate(lines) if line.startswith("Score"))
        del lines[k]
    with pytest.raises(TraceError, match="robot line before the run's `Score` line"):
        load_automode_history(corrupt(synth, no_score))

    def garbage(lines):
        lines.insert(5, "hello")
    with pytest.raises(TraceError, match=r"<text>:6: unrecognised line 'hello'"):
        load_automode_history(corrupt(synth, garbage))


def test_error_inconsistent_with_the_fsm(synth):
    def wrong_behaviour(lines):
        k = robot_line(lines, 0)
        lines[k] = lines[k].replace("--s0 0", "--s0 2")
    with pytest.raises(TraceError, match="behaviour code does not match"):
        load_automode_history(corrupt(synth, wrong_behaviour))

    def out_of_range(lines):
        k = robot_line(lines, 0)
        lines[k] = lines[k].replace("--s0 0", "--s7 0")
    with pytest.raises(TraceError, match="state out of range"):
        load_automode_history(corrupt(synth, out_of_range))

    def impossible(lines):  # a logged move 0 -> 2: no transition of state 0 leads there
        k = next(n for n, line in enumerate(lines) if " --s1 1 --c" in line)
        lines[k] = lines[k].replace(" --s1 1 ", " --s2 2 ")
    with pytest.raises(TraceError):
        load_automode_history(corrupt(synth, impossible))


def test_error_objective_and_score_mismatch(synth):
    def short(lines):
        del lines[next(n for n, line in enumerate(lines) if line.startswith("--t 59 --o"))]
    with pytest.raises(TraceError, match="59 objective lines for 60 robot steps"):
        load_automode_history(corrupt(synth, short))

    def score(lines):
        k = next(n for n, line in enumerate(lines) if line.startswith("Score"))
        lines[k] = "Score 12345"
    with pytest.raises(TraceError, match="Score 12345 but the objective lines end at"):
        load_automode_history(corrupt(synth, score))


def test_error_required_shape(synth):
    text = to_history(synth)
    with pytest.raises(TraceError, match="4 robot blocks, expected 20"):
        load_automode_history(text, robots=20)
    with pytest.raises(TraceError, match="60 steps per robot, expected 2500"):
        load_automode_history(text, steps=2500)
    assert load_automode_history(text, robots=4, steps=60).runs == 3


def test_error_files(tmp_path):
    with pytest.raises(TraceError, match="no such file"):
        load_traces(tmp_path / "missing.txt")
    empty = tmp_path / "empty.txt"
    empty.write_text("")
    with pytest.raises(TraceError, match="empty history file"):
        load_traces(empty)
    broken = tmp_path / "broken.gz"
    broken.write_bytes(gzip.compress(FULL.read_bytes())[:500])
    with pytest.raises(TraceError, match="corrupt or truncated gzip"):
        load_traces(broken)
    binary = tmp_path / "binary.txt"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(TraceError, match="not a text file"):
        load_traces(binary)
    header_only = tmp_path / "header.txt"
    header_only.write_text("--fsm-config 1 --nstates 1 --s0 1\n[INFO] x\nScore 3\n")
    with pytest.raises(TraceError, match="no robot blocks"):
        load_traces(header_only)


def test_error_second_fsm_in_the_file(synth):
    text = to_history(synth)
    other = "--fsm-config 8 --nstates 1 --s0 1\n"
    with pytest.raises(TraceError, match="second, different FSM"):
        load_automode_history(text + other)
