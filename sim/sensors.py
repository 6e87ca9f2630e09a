"""E-puck sensors, vectorised over robots (automode-semantics.md section 3).

Positions and headings are complex numbers: robot i is at z[i] = x + iy and faces h[i] = exp(i theta).
Rotations, bearings and vector sums are then single numpy operations. Every function takes its
noise as an argument (None: no noise), so tests can check the geometry exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sim.missions.base import Arena, Light, Wall

CArray = npt.NDArray[np.complex128]
FArray = npt.NDArray[np.float64]
BArray = npt.NDArray[np.bool_]

ROBOT_RADIUS = 0.035
ROBOT_HEIGHT = 0.076
WHEEL_BASE = 0.053
MAX_SPEED = 0.12  # m/s, 12 cm/s
SENSOR_ANGLES = np.deg2rad([17.0, 50.0, 90.0, 150.0, 210.0, 270.0, 310.0, 343.0])
SENSOR_DIRS = np.exp(1j * SENSOR_ANGLES)  # proximity and light sensors, counter-clockwise from the heading
#: where ARGoS casts the 8 proximity rays: argos3-epuck's epuck_entity.cpp adds an evenly spaced sensor ring from
#: PROXIMITY_SENSOR_RING_START_ANGLE = pi / 16, so at 11.25 + 45 k degrees, while each reading keeps its label
#: angle (SENSOR_ANGLES) in the controller's sums (docs/simulator.md, version 2)
PROX_RAY_ANGLES = np.pi / 16 + np.arange(8) * (np.pi / 4)
PROX_RAY_DIRS = np.exp(1j * PROX_RAY_ANGLES)
PROX_RING_RADIUS = ROBOT_RADIUS + 0.001  # as ARGoS's e-puck model: the rays start 1 mm outside the body
PROX_RANGE = 0.05
NOISE = 0.05  # uniform noise half-width of proximity, light and ground readings
LIGHT_MAX_DISTANCE = 2.5
LIGHT_THRESHOLD = 0.2  # RM 1.2: the light vector has length 1 if any sensor reads more than this
GROUND_OFFSETS = np.array([0.03 - 0.009j, 0.03 + 0.0j, 0.03 + 0.009j])
GROUND_HISTORY = 5  # RM 1.2 keeps the last 5 steps of the 3 ground sensors
RAB_RANGE = 0.7
RAB_LOSS = 0.85
RAB_TTL = 10
RAB_ELEVATION = 0.052
RAB_RANGE_OFFSET_CM = 7.0  # reported range = centre distance in cm - 7


@dataclass(frozen=True, eq=False)
class WallSet:
    """Wall boxes as arrays: centre `c`, inverse rotation `rot` (multiply to enter the box frame), half sizes."""

    c: CArray
    rot: CArray
    hl: FArray
    ht: FArray
    height: FArray
    boundary: BArray

    @classmethod
    def from_walls(cls, walls: tuple[Wall, ...]) -> WallSet:
        return cls(
            c=np.array([complex(*w.center) for w in walls], dtype=np.complex128),
            rot=np.exp(-1j * np.array([w.angle for w in walls], dtype=np.float64)),
            hl=np.array([w.length / 2 for w in walls], dtype=np.float64),
            ht=np.array([w.thickness / 2 for w in walls], dtype=np.float64),
            height=np.array([w.height for w in walls], dtype=np.float64),
            boundary=np.array([w.boundary for w in walls], dtype=bool),
        )

    def subset(self, mask: BArray) -> WallSet:
        return WallSet(self.c[mask], self.rot[mask], self.hl[mask], self.ht[mask], self.height[mask],
                       self.boundary[mask])

    def __len__(self) -> int:
        return self.c.shape[0]

    def distance(self, z: CArray) -> FArray:
        """Distance from points z (N,) to each box (N, W); 0 inside."""
        local = (z[:, None] - self.c) * self.rot
        dx = np.maximum(np.abs(local.real) - self.hl, 0.0)
        dy = np.maximum(np.abs(local.imag) - self.ht, 0.0)
        return np.hypot(dx, dy)

    def near(self, z: CArray, reach: float) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
        """(point, wall) index pairs whose box, grown by `reach` (as a square), contains the point."""
        local = (z[:, None] - self.c) * self.rot
        close = (np.abs(local.real) < self.hl + reach) & (np.abs(local.imag) < self.ht + reach)
        return np.nonzero(close)


def slab(o: CArray, u: CArray, hl: FArray, ht: FArray) -> tuple[FArray, FArray]:
    """Entry and exit parameters of the lines o + s u through boxes |x| <= hl, |y| <= ht (box frame).

    The line meets the box for s in [enter, exit] when enter <= exit (NaN on degenerate grazing cases,
    which then compare False: no hit).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        ix = 1.0 / u.real
        iy = 1.0 / u.imag
        t1 = (-hl - o.real) * ix
        t2 = (hl - o.real) * ix
        t3 = (-ht - o.imag) * iy
        t4 = (ht - o.imag) * iy
    enter = np.maximum(np.minimum(t1, t2), np.minimum(t3, t4))
    exit_ = np.minimum(np.maximum(t1, t2), np.maximum(t3, t4))
    return enter, exit_


def pair_distances(z: CArray) -> FArray:
    """Centre distances (R, R), with +inf on the diagonal so a robot is never its own neighbour."""
    d = np.abs(z[:, None] - z[None, :])
    np.fill_diagonal(d, np.inf)
    return d


# ---------------------------------------------------------------------------------------------
# Proximity


def proximity_reading(distance: FArray) -> FArray:
    """The calibrated e-puck curve 298.701 d^2 - 36.8961 d + 1.08212, clipped to [0, 1]; 0 beyond 5 cm."""
    d = np.minimum(distance, 1.0)
    value = np.clip((298.701 * d - 36.8961) * d + 1.08212, 0.0, 1.0)
    return np.where(distance <= PROX_RANGE, value, 0.0)


def proximity_distances(z: CArray, h: CArray, walls: WallSet, dist: FArray) -> FArray:
    """Hit distance (R, 8) of each proximity ray (5 cm from the ring, 1 mm outside the body); inf if none.

    A ray that starts inside an obstacle hits it at distance 0.
    """
    u = h[:, None] * PROX_RAY_DIRS  # ray directions (R, 8): ARGoS's ring, not the labels
    o = z[:, None] + PROX_RING_RADIUS * u  # ray origins
    hit = np.full(u.shape, np.inf)
    iw, bw = walls.near(z, PROX_RING_RADIUS + PROX_RANGE)
    if iw.size:
        rot = walls.rot[bw, None]
        enter, exit_ = slab((o[iw] - walls.c[bw, None]) * rot, u[iw] * rot, walls.hl[bw, None], walls.ht[bw, None])
        ok = (enter <= exit_) & (exit_ >= 0.0) & (enter <= PROX_RANGE)
        np.minimum.at(hit, iw, np.where(ok, np.maximum(enter, 0.0), np.inf))
    ir, jr = np.nonzero(dist < PROX_RING_RADIUS + PROX_RANGE + ROBOT_RADIUS)
    if ir.size:
        ur = u[ir]
        w = o[ir] - z[jr, None]
        b = (w * ur.conj()).real
        c = w.real * w.real + w.imag * w.imag - ROBOT_RADIUS ** 2
        disc = b * b - c
        t = -b - np.sqrt(np.maximum(disc, 0.0))
        t = np.where(c <= 0.0, 0.0, np.where((disc >= 0.0) & (t >= 0.0) & (t <= PROX_RANGE), t, np.inf))
        np.minimum.at(hit, ir, t)
    return hit


def proximity(z: CArray, h: CArray, walls: WallSet, dist: FArray, noise: FArray | None = None) -> FArray:
    """Proximity readings (R, 8) in [0, 1]: the calibrated curve of the hit distance, plus noise, clipped."""
    readings = proximity_reading(proximity_distances(z, h, walls, dist))
    if noise is not None:
        readings = np.clip(readings + noise, 0.0, 1.0)
    return readings


def sensor_vector(readings: FArray) -> CArray:
    """Sum over the 8 sensors of (reading at its angle), in the robot frame (R,)."""
    return readings @ SENSOR_DIRS


def proximity_vector(readings: FArray) -> CArray:
    """RM 1.2 proximity vector P: the sum of the readings at their angles, length clipped to 1."""
    p = readings @ SENSOR_DIRS
    length = np.abs(p)
    return np.where(length > 1.0, p / np.maximum(length, 1.0), p)


# ---------------------------------------------------------------------------------------------
# Light


def light_occluded(z: CArray, light: Light, walls: WallSet, dist: FArray) -> BArray:
    """Whether the 3-D ray from each robot (at floor level, as ARGoS) to the light is blocked (R,).

    Blockers: walls and other robots, each only where the ray passes below its top. The ray
    rises linearly from 0 to the light's height, so it is blocked when it enters a box (or a robot's
    cylinder) below that obstacle's height.
    """
    lxy = complex(light.position[0], light.position[1])
    lz = light.position[2]
    delta = lxy - z  # (R,)
    blocked = np.zeros(z.shape, dtype=bool)
    if len(walls):
        rot = walls.rot
        enter, exit_ = slab((z[:, None] - walls.c) * rot, delta[:, None] * rot, walls.hl, walls.ht)
        hit = (enter <= exit_) & (exit_ >= 0.0) & (enter <= 1.0) & (lz * np.maximum(enter, 0.0) < walls.height)
        blocked |= hit.any(axis=1)
    if lz > 0.0 and z.size > 1:
        # A robot j can block robot i's ray only where the ray is still below ROBOT_HEIGHT.
        reach = np.abs(delta) * min(ROBOT_HEIGHT / lz, 1.0) + ROBOT_RADIUS
        ii, jj = np.nonzero(dist < reach[:, None])
        if ii.size:
            d = delta[ii]
            w = z[ii] - z[jj]
            a = d.real * d.real + d.imag * d.imag
            b = (w * d.conj()).real
            c = w.real * w.real + w.imag * w.imag - ROBOT_RADIUS ** 2
            disc = b * b - a * c
            s = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
            hit = (disc >= 0.0) & (s >= 0.0) & (s <= 1.0) & (lz * s < ROBOT_HEIGHT)
            blocked[ii[hit]] = True
    return blocked


def light(z: CArray, h: CArray, arena_light: Light | None, walls: WallSet, dist: FArray,
          noise: FArray | None = None) -> FArray:
    """Light readings (R, 8): exp(-2 d) (1 - 2 |dtheta| / pi) per sensor within 90 degrees of the light.

    d is the 3-D distance from the robot to the light divided by the intensity; 0 beyond d = 2.5
    or when the light is occluded; plus noise, clipped to [0, 1].
    """
    readings = np.zeros(h.shape + (8,))
    if arena_light is not None and arena_light.intensity > 0.0:
        lx, ly, lz = arena_light.position
        delta = complex(lx, ly) - z
        d = np.sqrt(delta.real ** 2 + delta.imag ** 2 + lz * lz) / arena_light.intensity
        strength = np.where(d <= LIGHT_MAX_DISTANCE, np.exp(-2.0 * d), 0.0)
        strength[light_occluded(z, arena_light, walls, dist)] = 0.0
        rel = delta * h.conj()  # light direction in the robot frame
        angle = np.abs(np.angle(rel[:, None] * SENSOR_DIRS.conj()))
        readings = np.where(angle < np.pi / 2, 1.0 - angle * (2.0 / np.pi), 0.0) * strength[:, None]
    if noise is not None:
        readings = readings + noise
    return np.clip(readings, 0.0, 1.0)


def light_vector(readings: FArray) -> CArray:
    """RM 1.2 light vector L: unit length along the sum of the readings if any reading exceeds 0.2, else 0."""
    s = readings @ SENSOR_DIRS
    length = np.abs(s)
    unit = np.where(length > 0.0, s / np.where(length > 0.0, length, 1.0), 1.0 + 0.0j)
    return np.where((readings > LIGHT_THRESHOLD).any(axis=1), unit, 0.0j)


# ---------------------------------------------------------------------------------------------
# Ground


def ground(z: CArray, h: CArray, arena: Arena, noise: FArray | None = None) -> FArray:
    """Grey levels (R, 3) under the three ground sensors, plus noise, clipped to [0, 1]."""
    points = z[:, None] + h[:, None] * GROUND_OFFSETS
    values = arena.floor_at(points.real, points.imag)
    if noise is not None:
        values = np.clip(values + noise, 0.0, 1.0)
    return values


class GroundHistory:
    """RM 1.2 ground reading: the last 5 steps of the 3 sensors (15 values), initially all gray.

    Class black (0) if more than 10 values are < 0.03, white (2) if more than 10 are > 0.85, else
    gray (1): the codes of `sim.fsm.Ground`.
    """

    def __init__(self, robots: int) -> None:
        self.values = np.full((robots, 3 * GROUND_HISTORY), 0.5)
        self._slot = 0

    def push(self, values: FArray) -> npt.NDArray[np.uint8]:
        """Store this step's (R, 3) readings and return the ground classes (R,)."""
        k = 3 * self._slot
        self.values[:, k:k + 3] = values
        self._slot = (self._slot + 1) % GROUND_HISTORY
        black = np.count_nonzero(self.values < 0.03, axis=1) > 10
        white = np.count_nonzero(self.values > 0.85, axis=1) > 10
        return np.where(black, 0, np.where(white, 2, 1)).astype(np.uint8)


# ---------------------------------------------------------------------------------------------
# Range and bearing


def rab_line_of_sight(z: CArray, inrange: BArray, walls: WallSet) -> BArray:
    """Line of sight (R, R) between the robots in range: not crossed by another robot or a tall wall.

    `walls` should hold only the walls that can cut a line between two robots (the arena border is
    convex, so it never does) and that are taller than the RaB elevation.
    """
    los = np.zeros(inrange.shape, dtype=bool)
    iu, ju = np.nonzero(np.triu(inrange))
    if iu.size == 0:
        return los
    d = z[ju] - z[iu]  # (P,)
    blocked = np.zeros(iu.shape, dtype=bool)
    if z.size > 2:
        w = z[None, :] - z[iu, None]  # (P, R)
        dd = d.real * d.real + d.imag * d.imag
        s = (w * d.conj()[:, None]).real / dd[:, None]
        off = w - s * d[:, None]
        between = (s > 0.0) & (s < 1.0) & (off.real * off.real + off.imag * off.imag < ROBOT_RADIUS ** 2)
        k = np.arange(z.size)
        between &= (k != iu[:, None]) & (k != ju[:, None])  # the two ends never block themselves
        blocked |= between.any(axis=1)
    if len(walls):
        rot = walls.rot
        enter, exit_ = slab((z[iu, None] - walls.c) * rot, d[:, None] * rot, walls.hl, walls.ht)
        blocked |= ((enter <= exit_) & (exit_ >= 0.0) & (enter <= 1.0)).any(axis=1)
    clear = ~blocked
    los[iu, ju] = clear
    los[ju, iu] = clear
    return los


def rab_receive(z: CArray, dist: FArray, walls: WallSet, loss_draw: FArray | None = None,
                loss: float = RAB_LOSS) -> BArray:
    """Messages received this step (receiver, sender): in range (< 0.7 m), in sight, not lost.

    `loss_draw` holds one U(0, 1) per (receiver, sender); a message is lost when it is < `loss`.
    None: no loss (for tests of the geometry).
    """
    inrange = dist < RAB_RANGE
    received = rab_line_of_sight(z, inrange, walls)
    if loss_draw is not None:
        received &= loss_draw >= loss
    return received


def rab_vector(z: CArray, h: CArray, dist: FArray, received: BArray) -> CArray:
    """Per receiver, the sum over this step's messages of (1 / (1 + range_cm)) at the bearing (R,).

    range_cm = 100 * distance - 7, so 1 + range_cm = 100 d - 6; the bearing is the sender's direction
    in the receiver's frame. Multiply by alpha for RM 1.2's V(alpha).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        weight = np.where(received, 1.0 / (dist * (100.0 * dist - (RAB_RANGE_OFFSET_CM - 1.0))), 0.0)
    return h.conj() * (weight @ z - weight.sum(axis=1) * z)
