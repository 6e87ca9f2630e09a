"""Where the FSM graph's nodes go: states on a circle, each condition label placed off the other labels and edges.

Also the short names the graph and the recordings give states and transitions.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sim.fsm import FSM, Behaviour, Condition, emit_fsm, parse_fsm

_CONDITION_TEXT = {
    Condition.BLACK_FLOOR: "black floor", Condition.GRAY_FLOOR: "gray floor", Condition.WHITE_FLOOR: "white floor",
    Condition.NEIGHBOURS_COUNT: "neighbours", Condition.INVERTED_NEIGHBOURS_COUNT: "inv. neighbours",
    Condition.FIXED_PROBABILITY: "fixed prob.",
}


def behaviour_name(b: Behaviour) -> str:
    return b.name.lower().replace("_", "-")


def state_labels(fsm: FSM) -> list[str]:
    """Short state names, e.g. "s1 exploration"."""
    return [f"s{k} {behaviour_name(s.behaviour)}" for k, s in enumerate(fsm.states)]


def transition_label(fsm: FSM, i: int, j: int) -> str:
    """What transition j of state i tests, e.g. "black floor b=0.3" or "neighbours x=3 e=1.5"."""
    tr = fsm.states[i].transitions[j]
    if tr.w is None:
        return f"{_CONDITION_TEXT[tr.condition]} β={tr.p:.3g}"
    return f"{_CONDITION_TEXT[tr.condition]} ξ={tr.p:.3g} η={tr.w:.3g}"


def as_fsm(fsm: FSM | str) -> FSM:
    return parse_fsm(fsm, max_states=None) if isinstance(fsm, str) else fsm


# Graph labels are text boxes whose size the viewer sets from the text; the layout reserves this much
# per label (egui's default font, frame margins included) so that no two boxes overlap.
CHAR_WIDTH, LINE_HEIGHT, BOX_MARGIN = 7.2, 24.0, 16.0
MAX_DOTS = 20  # a state's label ends in a dot per robot (per robots/20 beyond 20): it grows with the count
_GAP = 10.0  # least free space between two boxes
ROOM_PER_TRANSITION = 90.0  # the states' circle widens by up to this per transition per state beyond one


def label_size(text: str) -> tuple[float, float]:
    """(width, height) reserved for a graph label."""
    lines = text.split("\n")
    return CHAR_WIDTH * max(len(line) for line in lines) + BOX_MARGIN, LINE_HEIGHT * len(lines)


@dataclass(frozen=True)
class GraphLayout:
    """Where the FSM graph's nodes go (graph view coordinates, y down), computed once per FSM.

    Nodes (`ids`, `labels`, `positions`, `sizes`: the room reserved for each label): the states first,
    labelled "s1 exploration: N" over a dot per robot in it (`state_label`), then one per transition
    with its condition. Edges run state -> condition -> target.
    """

    ids: list[str]
    labels: list[str]  # a state's is a template for `state_label`
    positions: list[tuple[float, float]]
    sizes: list[tuple[float, float]]
    edges: list[tuple[str, str]]

    def boxes(self) -> list[tuple[float, float, float, float]]:
        """(x0, y0, x1, y1) of every label."""
        return [(x - w / 2, y - h / 2, x + w / 2, y + h / 2) for (x, y), (w, h) in zip(self.positions, self.sizes,
                                                                                        strict=True)]

    def bounds(self, margin: float = 24.0) -> tuple[tuple[float, float], tuple[float, float]]:
        b = np.array(self.boxes())
        return ((float(b[:, 0].min()) - margin, float(b[:, 2].max()) + margin),
                (float(b[:, 1].min()) - margin, float(b[:, 3].max()) + margin))


def _overlap(a: tuple[float, ...], b: tuple[float, ...], gap: float = 0.0) -> bool:
    """Whether boxes a and b, given as (x, y, w, h) around their centres, come closer than `gap`."""
    return abs(a[0] - b[0]) < (a[2] + b[2]) / 2 + gap and abs(a[1] - b[1]) < (a[3] + b[3]) / 2 + gap


def segment_hits(p0: npt.ArrayLike, p1: npt.ArrayLike, boxes: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """(segments, boxes): whether segment p0[i]-p1[i] passes through the inside of box j = (x0, y0, x1, y1)
    (Liang-Barsky clipping; touching is not crossing)."""
    p0, p1, b = np.asarray(p0, float).reshape(-1, 2), np.asarray(p1, float).reshape(-1, 2), np.asarray(boxes, float)
    d = (p1 - p0)[:, None, :]
    lo, hi = np.zeros((len(p0), len(b))), np.ones((len(p0), len(b)))
    out = np.zeros_like(lo, dtype=bool)
    for axis in (0, 1):
        for p, q in ((-d[..., axis], p0[:, None, axis] - b[None, :, axis]),
                     (d[..., axis], b[None, :, axis + 2] - p0[:, None, axis])):
            p = np.broadcast_to(p, lo.shape)
            with np.errstate(divide="ignore", invalid="ignore"):
                t = q / p
            out |= (p == 0) & (q < 0)
            lo = np.where(p < 0, np.maximum(lo, t), lo)
            hi = np.where(p > 0, np.minimum(hi, t), hi)
    return (lo < hi) & ~out


def _grown(c: tuple[float, float, float, float], gap: float = _GAP / 2) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) of box (x, y, w, h) grown by `gap` on every side (the viewer's boxes are a little
    smaller than `label_size`, the margin keeps edges clear of them all the same)."""
    x, y, w, h = c
    return x - w / 2 - gap, y - h / 2 - gap, x + w / 2 + gap, y + h / 2 + gap


def _place(want: tuple[float, float], angle: float, size: tuple[float, float], ends: tuple[int, int],
           boxes: dict[int, tuple[float, float, float, float]], segments: list[tuple[int, int, tuple, tuple]],
           max_radius: float = 640.0) -> tuple[float, float, int]:
    """Where a condition's label goes: the point nearest `want` (rings of growing radius, each tried from
    `angle` outwards on both sides) where its box overlaps no placed box and the fewest edges cross a box
    that is not theirs: its own two edges (source -> it -> target, `ends`) through other boxes, and the
    other `segments` (node, node, from, to) through its box. The first spot with no crossing wins; where
    none is within `max_radius`, the one with the fewest. Returns (x, y, crossings)."""
    w, h = size
    # the edge from the source may not cross the target's box, nor the edge to the target the source's
    not_src, not_dst = (np.array([_grown(b) for k, b in boxes.items() if k != end]).reshape(-1, 4) for end in ends)
    src, dst = boxes[ends[0]][:2], boxes[ends[1]][:2]
    seg0 = np.array([a for _, _, a, _ in segments]).reshape(-1, 2)
    seg1 = np.array([b for _, _, _, b in segments]).reshape(-1, 2)
    best: tuple[int, float, float] | None = None
    for ring in range(int(max_radius / 6) + 1):
        r = 6.0 * ring
        n = max(1, int(2 * math.pi * r / 10.0))
        k = np.arange(n)
        a = angle + 2 * math.pi / n * ((k + 1) // 2) * np.where(k % 2, 1, -1)
        xy = np.stack([want[0] + r * np.cos(a), want[1] + r * np.sin(a)], axis=1)
        free = np.ones(n, dtype=bool)
        for x, y, bw, bh in boxes.values():  # no overlap with any placed box
            free &= ~((np.abs(xy[:, 0] - x) < (w + bw) / 2 + _GAP) & (np.abs(xy[:, 1] - y) < (h + bh) / 2 + _GAP))
        if not free.any():
            continue
        xy = xy[free]
        cost = (segment_hits(np.repeat([src], len(xy), 0), xy, not_src).sum(axis=1)
                + segment_hits(xy, np.repeat([dst], len(xy), 0), not_dst).sum(axis=1))
        if len(seg0):
            g = _GAP / 2
            mine = np.stack([xy[:, 0] - w / 2 - g, xy[:, 1] - h / 2 - g, xy[:, 0] + w / 2 + g, xy[:, 1] + h / 2 + g], 1)
            cost += segment_hits(seg0, seg1, mine).sum(axis=0)
        i = int(np.argmin(cost))  # the first of the ring's best: nearest `angle`
        if cost[i] == 0:
            return float(xy[i, 0]), float(xy[i, 1]), 0
        if best is None or cost[i] < best[0]:
            best = (int(cost[i]), float(xy[i, 0]), float(xy[i, 1]))
    if best is None:
        raise RuntimeError("no free spot for a graph label")  # not reached for the sizes of an FSM
    return best[1], best[2], best[0]


def _conditions(fsm: FSM, trans: list[tuple[int, int, int]], radius: float,
                sizes: list[tuple[float, float]]) -> tuple[dict[int, tuple[float, float, float, float]], int]:
    """States on a circle of `radius` (s0 on top) and each condition (node S + m: transition m, in state
    order) placed between its source and its target: the boxes (x, y, w, h) by node, and how many
    crossings of an edge and a label not its own were left."""
    S = fsm.n_states
    centres = [(radius * math.cos(a), radius * math.sin(a))
               for a in (-math.pi / 2 + 2 * math.pi * k / S for k in range(S))]
    boxes: dict[int, tuple[float, float, float, float]] = {
        k: (x, y, w, h) for k, ((x, y), (w, h)) in enumerate(zip(centres, sizes, strict=True))}
    wants = []
    for i, _, t in trans:
        (ax, ay), (bx, by) = centres[i], centres[t]
        dx, dy = bx - ax, by - ay
        norm = math.hypot(dx, dy) or 1.0
        # 45 % of the way, on the left seen from the source, so that i -> t and t -> i part
        wants.append(((ax + 0.45 * dx + dy / norm * 20, ay + 0.45 * dy - dx / norm * 20), math.atan2(-dx, dy)))

    def edges_but(m: int) -> list[tuple[int, int, tuple, tuple]]:
        """The edges of every condition but m: through its label once placed, else straight (where it will be)."""
        out = []
        for n, (i, _, t) in enumerate(trans):
            if n == m:
                continue
            if S + n in boxes:
                c = boxes[S + n][:2]
                out += [(i, S + n, centres[i], c), (S + n, t, c, centres[t])]
            else:
                out.append((i, t, centres[i], centres[t]))
        return out

    # place each condition, then twice more each with all the others in place (the first pass guessed them)
    for _ in range(3):
        left = 0
        for m, (i, j, t) in enumerate(trans):
            boxes.pop(S + m, None)
            size = label_size(transition_label(fsm, i, j))
            x, y, cost = _place(wants[m][0], wants[m][1], size, (i, t), boxes, edges_but(m))
            boxes[S + m] = (x, y, *size)
            left += cost
    return boxes, left


@functools.lru_cache(maxsize=64)
def _layout(fsm_text: str) -> GraphLayout:
    fsm = as_fsm(fsm_text)
    S = fsm.n_states
    names = state_labels(fsm)
    ids = [f"s{k}" for k in range(S)]
    labels = [f"{name}: {{}}" for name in names]
    sizes = [label_size(state_label(t, MAX_DOTS, MAX_DOTS)) for t in labels]  # at their largest
    radius = 0.0 if S == 1 else max(w for w, _ in sizes) / 2
    while True:  # the smallest circle (in 5 % steps) on which the states keep clear of each other
        centres = [(radius * math.cos(a), radius * math.sin(a))
                   for a in (-math.pi / 2 + 2 * math.pi * k / S for k in range(S))]
        placed = [(x, y, w, h) for (x, y), (w, h) in zip(centres, sizes, strict=True)]
        if not any(_overlap(placed[a], placed[b], 3 * _GAP) for a in range(S) for b in range(a + 1, S)):
            break
        radius = radius * 1.05 + 10.0
    trans = [(i, j, tr.target) for i, state in enumerate(fsm.states) for j, tr in enumerate(state.transitions)]
    base = radius
    # a denser FSM may need a wider circle, so that its conditions find room between the states, off the
    # edges: the narrowest of 0, 1/4, .., all of ROOM_PER_TRANSITION per transition per state beyond one
    # where no edge crosses a label not its own (the widest where none is)
    for widen in np.linspace(0.0, 1.0, 5) * ROOM_PER_TRANSITION * max(0.0, len(trans) / max(S, 1) - 1):
        boxes, crossings = _conditions(fsm, trans, base + widen, sizes)
        if crossings == 0:
            break
    ids += [f"s{i}:t{j}" for i, j, _ in trans]
    labels += [transition_label(fsm, i, j) for i, j, _ in trans]
    nodes = [boxes[n] for n in range(S + len(trans))]
    edges = [e for i, j, t in trans for e in ((f"s{i}", f"s{i}:t{j}"), (f"s{i}:t{j}", f"s{t}"))]
    return GraphLayout(ids, labels, [(x, y) for x, y, _, _ in nodes], [(w, h) for _, _, w, h in nodes], edges)


def state_label(template: str, count: int, robots: int) -> str:
    """A state's graph label: its name and robot count over a dot per robot (at most MAX_DOTS dots),
    so that the label, the node the viewer draws, grows with the count."""
    dots = count if robots <= MAX_DOTS else round(count * MAX_DOTS / robots)
    return template.format(count) + "\n" + "•" * dots


def graph_layout(fsm: FSM | str) -> GraphLayout:
    """States on a circle (s0 on top) just wide enough for their labels, wider (by at most
    ROOM_PER_TRANSITION per transition per state beyond one) where its conditions need room; each
    condition label at the spot nearest a point 45 % of the way from its source to its target, on the
    left of the line seen from the source (so i -> j and j -> i part), where it overlaps no other label
    and the fewest edges (state -> condition -> target, straight lines between node centres) cross a
    label that is not theirs: none where a spot within 640 allows. Three passes, the later ones with
    every other condition in place. A state's label gets the room it needs at its largest (a two-digit
    count, MAX_DOTS dots). Computed once per FSM (cached by its text)."""
    return _layout(emit_fsm(as_fsm(fsm), with_id=False))
