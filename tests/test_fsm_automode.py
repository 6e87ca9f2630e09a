"""pfsm reads FSM strings as ARGoS3-AutoMoDe's builder does: what it accepts, ARGoS runs the same way."""

from __future__ import annotations

from pathlib import Path

import pytest
from automode_builder import Unreadable, read_like_automode
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import fsms
from test_fsm import REFERENCE_LINES, corrupted

from sim.errors import FSMError
from sim.fsm import FSM, emit_fsm, parse_fsm, remove_state

ELITES = [line for line in (Path(__file__).parent / "data" / "chocolate_foraging_elites.txt").read_text().splitlines()
          if line.strip()]
# The example: state 1 of FSM 455 removed, as the seed's removal tooling writes it (no --n1, no --n3).
REMOVAL_455_1 = ("--nstates 4 --s0 4 --att0 4.47 --n0 1 --n0x0 1 --c0x0 1 --p0x0 0.37 --s1 5 --rep1 1.34 --s2 1 "
                 "--n2 3 --n2x0 0 --c2x0 5 --p2x0 0.86 --n2x1 0 --c2x1 5 --p2x1 0.37 --n2x2 2 --c2x2 2 --p2x2 0.85 "
                 "--s3 0 --rwm3 81")


def _without_id(fsm: FSM) -> FSM:
    return FSM(fsm.states)


def automode_spelling(fsm: FSM) -> str:
    """The canonical string without the `--n<i> 0` of absorbing states, as the seed's tooling writes it."""
    tokens = emit_fsm(fsm).split()
    pairs = [tokens[k:k + 2] for k in range(0, len(tokens), 2)]
    return " ".join(" ".join(p) for p in pairs if not (p[0].startswith("--n") and "x" not in p[0]
                                                         and p[0] != "--nstates" and p[1] == "0"))


def test_absent_transition_count_is_an_absorbing_state():
    fsm = parse_fsm(REMOVAL_455_1)
    assert [len(s.transitions) for s in fsm.states] == [1, 0, 3, 0]
    assert fsm == _without_id(remove_state(parse_fsm(ELITES[0]), 1).fsm)
    assert "--n1 0" in emit_fsm(fsm) and "--n3 0" in emit_fsm(fsm)  # the canonical form writes it
    assert parse_fsm(emit_fsm(fsm)) == fsm
    assert read_like_automode(REMOVAL_455_1) == fsm
    with pytest.raises(FSMError, match="--n1: missing flag"):
        parse_fsm(REMOVAL_455_1, strict=True)


@pytest.mark.parametrize("line", ELITES, ids=lambda s: s.split()[1])
def test_every_single_state_removal_of_the_elites_reads_in_automode_spelling(line):
    base = parse_fsm(line)
    for k in range(base.n_states):
        removed = remove_state(base, k).fsm
        text = automode_spelling(removed)
        assert parse_fsm(text) == removed and read_like_automode(text) == _without_id(removed)


@pytest.mark.parametrize("line", REFERENCE_LINES, ids=lambda s: s.split()[1])
def test_the_port_of_the_builder_reads_the_reference_fsms_as_pfsm(line):
    assert read_like_automode(line) == _without_id(parse_fsm(line))


def test_a_whole_automode_command_line_is_read_after_fsm_config():
    line = "automode_main -c foraging.argos --seed 3 --fsm-config --nstates 1 --s0 0 --rwm0 50"
    assert parse_fsm(line) == parse_fsm("--nstates 1 --s0 0 --rwm0 50")
    assert parse_fsm("--fsm-config 12 --nstates 1 --s0 1").id == "12"


@st.composite
def automode_orderings(draw):
    """An FSM and a string for it in an order AutoMoDe reads the same: flags shuffled inside their blocks,
    `--nstates` anywhere, and repeated flags (same value) after the original."""
    fsm = draw(fsms(max_states=4))
    rnd = draw(st.randoms(use_true_random=False))
    pairs = [p for p in zip(*[iter(emit_fsm(fsm, with_id=False).split())] * 2, strict=True)]
    states = []  # per state: its --s pair, then its other pairs, transition blocks kept in order
    for flag, value in pairs[1:]:
        if flag.startswith("--s"):
            states.append([[(flag, value)], []])
        elif "x" in flag and flag.startswith("--n"):
            states[-1][1].append([(flag, value)])
        elif "x" in flag:
            states[-1][1][-1].append((flag, value))
        else:
            states[-1][0].append((flag, value))
    body: list[tuple[str, str]] = []
    for own, blocks in states:
        seq: list[tuple[str, str]] = []
        for block in blocks:
            tail = block[1:]
            rnd.shuffle(tail)
            seq += [block[0]] + tail
        for pair in own[1:]:  # behaviour parameter and --n<i>: anywhere after --s<i>
            seq.insert(rnd.randint(0, len(seq)), pair)
        body += [own[0]] + seq
    body.insert(rnd.randint(0, len(body)), pairs[0])  # --nstates
    for _ in range(draw(st.integers(0, 3))):
        k = rnd.randrange(len(body))
        body.insert(rnd.randint(k + 1, len(body)), body[k])
    text = " ".join(f"{f} {v}" for f, v in body)
    return fsm, ("--fsm-config x " + text) if draw(st.booleans()) else text


@settings(max_examples=400, deadline=None)
@given(automode_orderings())
def test_orders_automode_reads_the_same_parse_to_the_same_fsm(case):
    fsm, text = case
    assert _without_id(parse_fsm(text)) == _without_id(fsm) == read_like_automode(text)


@st.composite
def shuffled_pairs(draw):
    tokens = emit_fsm(draw(fsms(max_states=4)), with_id=False).split()
    pairs = [tokens[k:k + 2] for k in range(0, len(tokens), 2)]
    return " ".join(" ".join(p) for p in draw(st.permutations(pairs)))


@settings(max_examples=600, deadline=None)
@given(corrupted() | shuffled_pairs())
def test_whatever_pfsm_accepts_automode_reads_as_the_same_fsm(text):
    try:
        fsm = parse_fsm(text)
    except FSMError:
        return
    try:
        assert read_like_automode(text) == _without_id(fsm)
    except Unreadable as exc:
        pytest.fail(f"pfsm accepts a string AutoMoDe cannot read ({exc}): {text}")
