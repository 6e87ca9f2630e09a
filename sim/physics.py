"""The pymunk world: e-puck bodies driven like ARGoS's dynamics2d differential steering.

ARGoS drives each robot through a kinematic control body: a pivot joint (max force 1.5 N, no
position correction) makes the body's velocity follow the control body's, whose velocity is set
once per control step to the unicycle speed along the heading at the start of the step; a gear
joint (max torque 1.5) does the same for the angular velocity. 10 sub-steps of 0.01 s.

We keep the pivot joint exactly. The gear joint is replaced by an equivalent: the robot body has
an infinite moment of inertia and its angular velocity is set directly, after the first sub-step
(the gear joint takes effect in the first sub-step's solve, so the first position update still
uses the previous angular velocity). The gear joint never saturates in practice: contact torques
are at most friction x radius x normal force (~0.04 N m for the forces at play), far below 1.5,
and it reaches any commanded angular velocity within one sub-step. See docs/simulator.md.

Per-body traffic goes through pymunk's batch API: per control step one write of the velocities,
one of the angular velocities and one read of the poses, with no Python loop over bodies. The
batch calls are made on their C entry points with structures built once (pymunk's wrappers cost
~10 us a call); `_BatchIO` checks the shortcut against the public API at start-up and falls back
to it if pymunk's internals differ.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pymunk
import pymunk.batch as pb

from sim._kernels import drive
from sim.missions.base import Arena
from sim.sensors import ROBOT_RADIUS, WHEEL_BASE

SUBSTEPS = 10
CONTROL_STEP = 0.1
ROBOT_MASS = 0.4
MAX_FORCE = 1.5
ROBOT_FRICTION = 0.7
WALL_FRICTION = 0.1  # ARGoS static boxes: "little contact friction to help sliding away"
SOLVER_ITERATIONS = 10  # ARGoS dynamics2d default

_READ = pb.BodyFields.ANGLE | pb.BodyFields.POSITION | pb.BodyFields.VELOCITY | pb.BodyFields.ANGULAR_VELOCITY


class _BatchIO:
    """Batch read of all bodies' (angle, x, y, vx, vy, w) and writes of velocities / angular velocities.

    `records` is a numpy view (bodies, 6) of the read buffer, refreshed in place by `read`.
    `velocity` (bodies, 2) and `omega` (bodies,) are the write records, applied by `write_*`.
    """

    def __init__(self, space: pymunk.Space, rows: int) -> None:
        self.space = space
        self.rows = rows
        layout = pb.get_body_layout(_READ)
        self.stride = layout.float_stride
        self.cols = {f: layout[f][0] for f in (pb.BodyFields.ANGLE, pb.BodyFields.POSITION,
                                               pb.BodyFields.VELOCITY, pb.BodyFields.ANGULAR_VELOCITY)}
        self._read_buf = pb.Buffer()
        self.velocity = np.zeros((rows, 2))
        self._velocity_buf = pb.Buffer()
        self._velocity_buf.set_float_buf(self.velocity)
        self.omega = np.zeros(rows)
        self._omega_buf = pb.Buffer()
        self._omega_buf.set_float_buf(self.omega)
        self._fast = False
        self._public_read()
        try:
            self._setup_fast()
        except (AttributeError, ImportError, TypeError):  # pragma: no cover - other pymunk internals
            self._fast = False

    # public API (reference and fallback)
    def _public_read(self) -> None:
        self._read_buf.clear()
        pb.get_space_bodies(self.space, _READ, self._read_buf)
        self.records = np.frombuffer(self._read_buf.float_buf(), dtype=np.float64).reshape(self.rows, self.stride)

    def _setup_fast(self) -> None:
        from pymunk._chipmunk import ffi, lib

        self._lib, self._ffi = lib, ffi
        self._space_ptr = self.space._space
        self._get_fn = ffi.addressof(lib, "pmSpaceBodyGetIteratorFuncBatched")
        self._set_fn = ffi.addressof(lib, "pmSpaceBodySetIteratorFuncBatched")
        self._keep = []

        def data(fields: pb.BodyFields, buf: pb.Buffer):
            d = ffi.new("pmBatchedData *")
            d.fields = fields.value
            d.floatArray = buf._float_arr
            d.intArray = buf._int_arr
            self._keep.append(d)
            return d

        self._get_data = data(_READ, self._read_buf)
        self._vel_data = data(pb.BodyFields.VELOCITY, self._velocity_buf)
        self._omega_data = data(pb.BodyFields.ANGULAR_VELOCITY, self._omega_buf)
        self._float_arr = self._read_buf._float_arr
        self._ptr = int(ffi.cast("uintptr_t", self._float_arr.arr))
        reference = self.records.copy()
        self._fast = True
        self.read()
        if not np.array_equal(reference, self.records):  # pragma: no cover - defensive
            self._fast = False
            self._public_read()

    def read(self) -> None:
        if not self._fast:
            self._public_read()
            return
        arr = self._float_arr
        arr.num = 0
        self._lib.cpSpaceEachBody(self._space_ptr, self._get_fn, self._get_data)
        if int(self._ffi.cast("uintptr_t", arr.arr)) != self._ptr:  # pragma: no cover - buffer moved
            self._ptr = int(self._ffi.cast("uintptr_t", arr.arr))
            self.records = np.frombuffer(self._read_buf.float_buf(), dtype=np.float64).reshape(self.rows,
                                                                                              self.stride)

    def _write(self, fields: pb.BodyFields, buf: pb.Buffer, data) -> None:
        if not self._fast:
            pb.set_space_bodies(self.space, fields, buf)
            return
        arr = buf._float_arr
        num = arr.num
        arr.num = 0
        self._lib.cpSpaceEachBody(self._space_ptr, self._set_fn, data)
        arr.num = num

    def write_velocity(self) -> None:
        self._write(pb.BodyFields.VELOCITY, self._velocity_buf, getattr(self, "_vel_data", None))

    def write_omega(self) -> None:
        self._write(pb.BodyFields.ANGULAR_VELOCITY, self._omega_buf, getattr(self, "_omega_data", None))


class PhysicsWorld:
    """Robots (discs of radius 0.035 m, 0.4 kg, friction 0.7, no elasticity) and static wall boxes.

    After each `step`, `x`, `y`, `theta` (R,) hold the robots' poses (views, overwritten by the
    next step: copy what you keep).
    """

    def __init__(self, arena: Arena, x: npt.ArrayLike, y: npt.ArrayLike, theta: npt.ArrayLike) -> None:
        x, y, theta = (np.asarray(a, dtype=np.float64) for a in (x, y, theta))
        self.robots = x.shape[0]
        space = pymunk.Space()
        space.iterations = SOLVER_ITERATIONS
        bodies, controls = [], []
        for i in range(self.robots):  # robots first: their batch records are then rows 0..R-1
            body = pymunk.Body(ROBOT_MASS, math.inf)
            body.position = (float(x[i]), float(y[i]))
            body.angle = float(theta[i])
            shape = pymunk.Circle(body, ROBOT_RADIUS)
            shape.friction = ROBOT_FRICTION
            shape.elasticity = 0.0
            space.add(body, shape)
            bodies.append(body)
        for body in bodies:
            control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            pivot = pymunk.PivotJoint(body, control, (0.0, 0.0), (0.0, 0.0))
            pivot.max_bias = 0.0  # no position correction: the joint acts on velocities only
            pivot.max_force = MAX_FORCE
            space.add(control, pivot)
            controls.append(control)
        for wall in arena.walls:
            poly = pymunk.Poly(space.static_body, wall.corners())
            poly.friction = WALL_FRICTION
            poly.elasticity = 0.0
            space.add(poly)
        self.space = space
        self._bodies = bodies  # keep the Python objects alive
        self._controls = controls
        # Map the native body order of the batch API onto robot indices.
        ids = pb.Buffer()
        pb.get_space_bodies(space, pb.BodyFields.BODY_ID, ids)
        order = {int(b): row for row, b in enumerate(np.frombuffer(ids.int_buf(), dtype=np.uintp))}
        self._robot_rows = np.array([order[b.id] for b in bodies], dtype=np.int64)
        self._control_rows = np.array([order[c.id] for c in controls], dtype=np.int64)
        self._step = _raw_stepper(space)
        self._io = _BatchIO(space, len(order))
        self._views()

    def close(self) -> None:
        """Take every body, shape and joint out of the space.

        The bodies live in reference cycles and are freed later by the garbage collector, maybe
        in another thread; a body still attached to a (possibly freed) space is not safe to free
        then, an orphan body is.
        """
        space = self.space
        space.remove(*space.constraints, *space.shapes, *space.bodies)

    def _views(self) -> None:
        records = self._io.records
        cols = self._io.cols
        rows = self._robot_rows
        self._contiguous = bool(rows.size) and np.array_equal(rows, np.arange(rows[0], rows[0] + rows.size))
        if self._contiguous:
            robot = records[rows[0]:rows[0] + rows.size]  # a view: refreshed in place by each read
        else:  # pragma: no cover - pymunk keeps dynamic bodies in insertion order
            robot = records[rows]
        self.theta = robot[:, cols[pb.BodyFields.ANGLE]]
        self.x = robot[:, cols[pb.BodyFields.POSITION]]
        self.y = robot[:, cols[pb.BodyFields.POSITION] + 1]
        self._records = records

    @property
    def z(self) -> npt.NDArray[np.complex128]:
        """Robot centres as complex numbers x + iy (a copy)."""
        return self.x + 1j * self.y

    @property
    def h(self) -> npt.NDArray[np.complex128]:
        """Robot headings as unit complex numbers exp(i theta) (a copy)."""
        return np.exp(1j * self.theta)

    def step(self, wheels: npt.NDArray[np.float64], gauss: npt.NDArray[np.float64], noise: float) -> None:
        """One control step from wheel commands (R, 2) in m/s, each multiplied by (1 + noise * gauss).

        The control bodies move at the unicycle speed along the current heading, the robots turn at
        (right - left) / wheel base; 10 sub-steps of 0.01 s; then the poses are read back.
        """
        io = self._io
        cols = io.cols
        drive(wheels, gauss, noise, WHEEL_BASE, io.records, cols[pb.BodyFields.ANGLE],
              cols[pb.BodyFields.VELOCITY], cols[pb.BodyFields.ANGULAR_VELOCITY], self._robot_rows,
              self._control_rows, io.velocity, io.omega)
        step = self._step
        dt = CONTROL_STEP / SUBSTEPS
        io.write_velocity()
        step(dt)
        io.write_omega()
        for _ in range(SUBSTEPS - 1):
            step(dt)
        io.read()
        if not self._contiguous or io.records is not self._records:
            self._views()


def _raw_stepper(space: pymunk.Space):
    """`space.step` without pymunk's per-call Python bookkeeping (~4 us a call, 10 calls a step).

    Safe here: nothing is added or removed during a run and no callbacks are installed. Falls back
    to `space.step` if pymunk's internals are not as expected.
    """
    space.step(0.0)  # let pymunk run its one-time checks of the bodies (a zero step changes nothing)
    try:
        from pymunk._chipmunk import lib

        handle = space._space
        cp_step = lib.cpSpaceStep
    except (ImportError, AttributeError):  # pragma: no cover
        return space.step
    return lambda dt: cp_step(handle, dt)
