"""The arena drawn once (static): floor raster, walls, light, from a mission's plain geometry.

The geometry comes from `sim.missions` (`Arena`: box walls, floor discs and rectangles painted
over a background grey level, a light or None); it is pure numpy, so this never loads pymunk.
rerun's 2-D views draw +y downwards (rerun issue #1387); the arena root carries a mirror
transform so the arena appears as seen from above with +y up, while every logged value stays
in arena coordinates (metres).
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from sim.missions.base import Arena, Mission

if TYPE_CHECKING:
    import rerun as rr

FLOOR_RESOLUTION = 0.01  # metres per floor-image pixel
WALL_COLOUR = (70, 50, 40)
LIGHT_COLOUR = (255, 210, 0)
MIRROR_Y = (1.0, -1.0, 1.0)  # +y up in rerun's y-down 2-D views
OUTSIDE_COLOUR = (62, 66, 76)  # view background beyond the walls: a blue-grey no floor patch has
LIGHT_RADIUS = 0.05
LEGEND_COLUMNS, LEGEND_ROW = 3, 0.14  # colour legend under the arena: 3 entries a row, rows 14 cm apart


def arena_of(mission: str | Mission | Arena) -> Arena:
    """The arena of a mission given by name, as a Mission object, or as an Arena already."""
    if isinstance(mission, Arena):
        return mission
    from sim.missions import get_mission

    return get_mission(mission).arena


def grey_to_rgb(level: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """Display colour of a floor grey level (0 black .. 1 white), kept off pure black and white."""
    return np.round(35.0 + 200.0 * np.clip(np.asarray(level, dtype=np.float64), 0.0, 1.0)).astype(np.uint8)


def _inside_border(arena: Arena, x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
    """Points inside the convex border (the walls marked `boundary`); all points when there is none."""
    inside = np.ones(np.broadcast_shapes(x.shape, y.shape), dtype=bool)
    border = [w for w in arena.walls if w.boundary]
    if not border:
        return inside
    cx = float(np.mean([w.center[0] for w in border]))
    cy = float(np.mean([w.center[1] for w in border]))
    for w in border:
        nx, ny = -math.sin(w.angle), math.cos(w.angle)  # normal of the wall, pointed away from the centre
        if nx * (w.center[0] - cx) + ny * (w.center[1] - cy) < 0:
            nx, ny = -nx, -ny
        inside &= nx * (x - w.center[0]) + ny * (y - w.center[1]) <= 0.0
    return inside


@functools.lru_cache(maxsize=8)  # arenas are frozen dataclasses: a search draws the same one again and again
def floor_image(arena: Arena, resolution: float = FLOOR_RESOLUTION) -> tuple[npt.NDArray[np.uint8], float, float]:
    """RGBA raster of the floor (OUTSIDE_COLOUR beyond the border: the viewer draws transparent pixels
    black) and the (x, y) of its pixel (0, 0) corner.

    Row r covers y in [y0 + r res, y0 + (r + 1) res]; column c covers x likewise. Read-only (cached).
    """
    corners = np.array([c for w in arena.walls for c in w.corners()]) if arena.walls else np.zeros((1, 2))
    half = max(float(np.abs(corners).max()), 0.1) + resolution
    n = int(math.ceil(2 * half / resolution))
    x0 = y0 = -half
    centres = x0 + (np.arange(n) + 0.5) * resolution
    x, y = np.meshgrid(centres, centres)  # rows index y, columns index x
    rgba = np.full((n, n, 4), 255, dtype=np.uint8)
    rgba[..., :3] = np.where(_inside_border(arena, x, y)[..., None], grey_to_rgb(arena.floor_at(x, y))[..., None],
                             np.array(OUTSIDE_COLOUR, dtype=np.uint8))
    rgba.flags.writeable = False
    return rgba, x0, y0


def log_arena(rec: rr.RecordingStream, root: str, arena: Arena) -> None:
    """Log the arena under `root` (static): mirror transform, floor image, walls, light."""
    import rerun as rr

    rec.log(root, rr.Transform3D(scale=MIRROR_Y), static=True)
    image, x0, y0 = floor_image(arena)
    rec.log(f"{root}/floor", rr.Transform3D(translation=(x0, y0, 0.0), scale=(FLOOR_RESOLUTION,) * 3), static=True)
    rec.log(f"{root}/floor", rr.Image(image, color_model="RGBA", draw_order=-10.0), static=True)
    if arena.walls:
        strips = []
        radii = []
        for w in arena.walls:
            c, s = math.cos(w.angle), math.sin(w.angle)
            half = w.length / 2
            strips.append([(w.center[0] - c * half, w.center[1] - s * half),
                           (w.center[0] + c * half, w.center[1] + s * half)])
            radii.append(max(w.thickness / 2, 0.006))
        rec.log(f"{root}/walls", rr.LineStrips2D(strips, radii=radii, colors=[WALL_COLOUR], draw_order=20.0),
                static=True)
    if arena.light is not None:
        (lx, ly, lz), intensity = arena.light.position, arena.light.intensity
        rec.log(f"{root}/light", rr.Points2D([(lx, ly)], radii=[LIGHT_RADIUS], colors=[LIGHT_COLOUR],
                                             labels=[f"light (z {lz:g} m, intensity {intensity:g})"],
                                             draw_order=40.0), static=True)


def arena_extent(arena: Arena) -> tuple[float, float, float, float]:
    """(xmin, xmax, ymin, ymax) of everything drawn: walls and the light (which may stand outside them)."""
    pts = [c for w in arena.walls for c in w.corners()] or [(-1.0, -1.0), (1.0, 1.0)]
    if arena.light is not None:
        lx, ly, _ = arena.light.position
        pts += [(lx - LIGHT_RADIUS, ly - LIGHT_RADIUS), (lx + LIGHT_RADIUS, ly + LIGHT_RADIUS)]
    xy = np.asarray(pts, dtype=np.float64)
    return float(xy[:, 0].min()), float(xy[:, 0].max()), float(xy[:, 1].min()), float(xy[:, 1].max())


def legend_positions(arena: Arena, n: int) -> list[tuple[float, float]]:
    """Where the n entries of the colour legend go: rows of LEGEND_COLUMNS under the arena (arena coordinates)."""
    x0, x1, y0, _ = arena_extent(arena)
    step = (x1 - x0) / LEGEND_COLUMNS
    return [(x0 + step * (k % LEGEND_COLUMNS + 0.5), y0 - LEGEND_ROW * (k // LEGEND_COLUMNS + 0.6)) for k in range(n)]


def view_bounds(arena: Arena, legend: int = 0) -> tuple[tuple[float, float], tuple[float, float]]:
    """(x_range, y_range) of a 2-D view showing the whole arena, its light and a legend of `legend` entries,
    in the view's own space (y mirrored, see MIRROR_Y)."""
    x0, x1, y0, y1 = arena_extent(arena)
    rows = -(-legend // LEGEND_COLUMNS)
    y0 -= LEGEND_ROW * (rows + 0.3) if rows else 0.0
    m = 0.04
    return (x0 - m, x1 + m), (-y1 - m, -y0 + m)


def describe_arena(arena: Any) -> str:
    """One line naming what the arena holds (for text documents)."""
    patches = ", ".join(
        f"disc r={p.radius:g} at ({p.center[0]:g}, {p.center[1]:g}) grey {p.colour:g}" if hasattr(p, "radius")
        else f"rect x[{p.xmin:g}, {p.xmax:g}] y[{p.ymin:g}, {p.ymax:g}] grey {p.colour:g}"
        for p in arena.patches)
    light = "no light" if arena.light is None else f"light at {tuple(arena.light.position)}"
    return f"{len(arena.walls)} walls; floor grey {arena.floor:g}; patches: {patches or 'none'}; {light}"
