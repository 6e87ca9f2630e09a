"""Compiled (numba) hot path of a control step: all sensors, and the behaviour modules.

The numpy functions of `sim.sensors` and `sim.behaviours.wheels_from_vector` are the readable
reference of the same formulas; tests check that these kernels agree with them. Why numba: a
control step has ~240 us of budget (0.6 s per 2500-step run) and the physics takes ~100 us; the
numpy version of the sensors needs ~100 small-array calls per step (~1 ms). Compiled once and
cached on disk (`cache=True`), so only the first run on a machine pays the compile time.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sim.sensors import (
    GROUND_OFFSETS,
    LIGHT_MAX_DISTANCE,
    LIGHT_THRESHOLD,
    MAX_SPEED,
    NOISE,
    PROX_RANGE,
    PROX_RAY_ANGLES,
    PROX_RING_RADIUS,
    RAB_RANGE,
    RAB_RANGE_OFFSET_CM,
    ROBOT_HEIGHT,
    ROBOT_RADIUS,
    SENSOR_ANGLES,
)

_CA = np.cos(SENSOR_ANGLES)  # the sensors' label angles: the controller's vector sums, the light sensors
_SA = np.sin(SENSOR_ANGLES)
_RAY_CA = np.cos(PROX_RAY_ANGLES)  # where the proximity rays point (ARGoS's ring)
_RAY_SA = np.sin(PROX_RAY_ANGLES)
_GX = GROUND_OFFSETS.real.copy()
_GY = GROUND_OFFSETS.imag.copy()
_PI = math.pi


@njit(cache=True)
def _slab(ox, oy, ux, uy, hl, ht):
    """Entry and exit parameters of the line o + s u through the box |x| <= hl, |y| <= ht."""
    if ux != 0.0:
        a = (-hl - ox) / ux
        b = (hl - ox) / ux
        tx0 = min(a, b)
        tx1 = max(a, b)
    elif abs(ox) <= hl:
        tx0 = -np.inf
        tx1 = np.inf
    else:
        return np.inf, -np.inf
    if uy != 0.0:
        a = (-ht - oy) / uy
        b = (ht - oy) / uy
        ty0 = min(a, b)
        ty1 = max(a, b)
    elif abs(oy) <= ht:
        ty0 = -np.inf
        ty1 = np.inf
    else:
        return np.inf, -np.inf
    return max(tx0, ty0), min(tx1, ty1)


@njit(cache=True)
def sense(x, y, theta, wall, patches, env, u, hist, ring, t, sensed, ints, received):
    """All sensors of one step for all robots, written into `sensed`, `ints`, `received`.

    x, y, theta (R,): poses. wall (W, 8): centre x, y, inverse rotation cos, sin, half length, half
    thickness, height, blocks-RaB flag. patches (P, 6): kind (0 disc, 1 rect), disc cx, cy, r (rect
    xmin, xmax, ymin, ymax), colour. env: light x, y, z, intensity (0: no light), floor colour, RaB
    loss probability. u: U(0, 1) draws, (R, 19) sensor noise then (R, R) message loss. hist (R, 15)
    ground history; ring (TTL, R, 2) RaB buffer; t the step (selects the slots).
    Outputs: sensed (R, 21) = proximity 0:8, light 8:16, ground values 16:19, RaB vector 19:21
    (without alpha, summed over the buffer); ints (R, 2) = ground class, neighbour count;
    received (R, R) (receiver, sender).
    """
    R = x.shape[0]
    noise = u[:R * 19].reshape((R, 19))
    loss = u[R * 19:R * 19 + R * R].reshape((R, R))
    loss_p = env[5]
    floor = env[4]
    slot = t % (hist.shape[1] // 3)
    ring_slot = t % ring.shape[0]
    prox = sensed[:, 0:8]
    light = sensed[:, 8:16]
    gvals = sensed[:, 16:19]
    rab = sensed[:, 19:21]
    gclass = ints[:, 0]
    nb = ints[:, 1]
    cs = np.cos(theta)
    sn = np.sin(theta)
    W = wall.shape[0]
    reach = PROX_RING_RADIUS + PROX_RANGE
    pair_reach2 = (reach + ROBOT_RADIUS) ** 2
    r2 = ROBOT_RADIUS * ROBOT_RADIUS
    near_w = np.empty(W, dtype=np.bool_)
    near_r = np.empty(R, dtype=np.bool_)
    # ---- proximity
    for i in range(R):
        for w in range(W):
            ax = x[i] - wall[w, 0]
            ay = y[i] - wall[w, 1]
            lx = ax * wall[w, 2] - ay * wall[w, 3]
            ly = ax * wall[w, 3] + ay * wall[w, 2]
            near_w[w] = abs(lx) < wall[w, 4] + reach and abs(ly) < wall[w, 5] + reach
        for j in range(R):
            dx = x[j] - x[i]
            dy = y[j] - y[i]
            near_r[j] = j != i and dx * dx + dy * dy < pair_reach2
        for k in range(8):
            ux = cs[i] * _RAY_CA[k] - sn[i] * _RAY_SA[k]
            uy = sn[i] * _RAY_CA[k] + cs[i] * _RAY_SA[k]
            ox = x[i] + PROX_RING_RADIUS * ux
            oy = y[i] + PROX_RING_RADIUS * uy
            best = np.inf
            for w in range(W):
                if near_w[w]:
                    ax = ox - wall[w, 0]
                    ay = oy - wall[w, 1]
                    lox = ax * wall[w, 2] - ay * wall[w, 3]
                    loy = ax * wall[w, 3] + ay * wall[w, 2]
                    lux = ux * wall[w, 2] - uy * wall[w, 3]
                    luy = ux * wall[w, 3] + uy * wall[w, 2]
                    enter, exit_ = _slab(lox, loy, lux, luy, wall[w, 4], wall[w, 5])
                    if enter <= exit_ and exit_ >= 0.0 and enter <= PROX_RANGE:
                        t = max(enter, 0.0)
                        if t < best:
                            best = t
            for j in range(R):
                if near_r[j]:
                    wx = ox - x[j]
                    wy = oy - y[j]
                    b = wx * ux + wy * uy
                    c = wx * wx + wy * wy - r2
                    if c <= 0.0:
                        best = 0.0
                    else:
                        disc = b * b - c
                        if disc >= 0.0:
                            t = -b - math.sqrt(disc)
                            if 0.0 <= t <= PROX_RANGE and t < best:
                                best = t
            value = 0.0
            if best <= PROX_RANGE:
                value = min(max((298.701 * best - 36.8961) * best + 1.08212, 0.0), 1.0)
            value += (2.0 * noise[i, k] - 1.0) * NOISE
            prox[i, k] = min(max(value, 0.0), 1.0)
    # ---- light
    lx, ly, lz, intensity = env[0], env[1], env[2], env[3]
    for i in range(R):
        strength = 0.0
        rel = 0.0
        if intensity > 0.0:
            dx = lx - x[i]
            dy = ly - y[i]
            d3 = math.sqrt(dx * dx + dy * dy + lz * lz) / intensity
            blocked = False
            for w in range(W):
                ax = x[i] - wall[w, 0]
                ay = y[i] - wall[w, 1]
                lox = ax * wall[w, 2] - ay * wall[w, 3]
                loy = ax * wall[w, 3] + ay * wall[w, 2]
                lux = dx * wall[w, 2] - dy * wall[w, 3]
                luy = dx * wall[w, 3] + dy * wall[w, 2]
                enter, exit_ = _slab(lox, loy, lux, luy, wall[w, 4], wall[w, 5])
                if enter <= exit_ and exit_ >= 0.0 and enter <= 1.0 and lz * max(enter, 0.0) < wall[w, 6]:
                    blocked = True
                    break
            if not blocked and lz > 0.0:
                a = dx * dx + dy * dy
                rreach = math.sqrt(a) * min(ROBOT_HEIGHT / lz, 1.0) + ROBOT_RADIUS
                for j in range(R):
                    if j == i:
                        continue
                    wx = x[i] - x[j]
                    wy = y[i] - y[j]
                    if wx * wx + wy * wy >= rreach * rreach:
                        continue
                    b = wx * dx + wy * dy
                    c = wx * wx + wy * wy - r2
                    disc = b * b - a * c
                    if disc >= 0.0:
                        s = (-b - math.sqrt(disc)) / a
                        if 0.0 <= s <= 1.0 and lz * s < ROBOT_HEIGHT:
                            blocked = True
                            break
            if not blocked and d3 <= LIGHT_MAX_DISTANCE:
                strength = math.exp(-2.0 * d3)
                rel = math.atan2(-sn[i] * dx + cs[i] * dy, cs[i] * dx + sn[i] * dy)
        for k in range(8):
            value = 0.0
            if strength > 0.0:
                diff = rel - SENSOR_ANGLES[k]
                while diff > _PI:
                    diff -= 2.0 * _PI
                while diff < -_PI:
                    diff += 2.0 * _PI
                diff = abs(diff)
                if diff < 0.5 * _PI:
                    value = strength * (1.0 - diff * (2.0 / _PI))
            value += (2.0 * noise[i, 8 + k] - 1.0) * NOISE
            light[i, k] = min(max(value, 0.0), 1.0)
    # ---- ground, with RM 1.2's 5-step history
    P = patches.shape[0]
    for i in range(R):
        for m in range(3):
            px = x[i] + cs[i] * _GX[m] - sn[i] * _GY[m]
            py = y[i] + sn[i] * _GX[m] + cs[i] * _GY[m]
            colour = floor
            for q in range(P):
                if patches[q, 0] == 0.0:
                    ex = px - patches[q, 1]
                    ey = py - patches[q, 2]
                    if ex * ex + ey * ey <= patches[q, 3] * patches[q, 3]:
                        colour = patches[q, 5]
                elif patches[q, 1] <= px <= patches[q, 2] and patches[q, 3] <= py <= patches[q, 4]:
                    colour = patches[q, 5]
            value = min(max(colour + (2.0 * noise[i, 16 + m] - 1.0) * NOISE, 0.0), 1.0)
            gvals[i, m] = value
            hist[i, 3 * slot + m] = value
        black = 0
        white = 0
        for m in range(hist.shape[1]):
            if hist[i, m] < 0.03:
                black += 1
            elif hist[i, m] > 0.85:
                white += 1
        gclass[i] = 0 if black > 10 else (2 if white > 10 else 1)
    # ---- range and bearing
    for i in range(R):
        nb[i] = 0
        ring[ring_slot, i, 0] = 0.0
        ring[ring_slot, i, 1] = 0.0
        for j in range(R):
            received[i, j] = False
    for i in range(R):
        for j in range(i + 1, R):
            dx = x[j] - x[i]
            dy = y[j] - y[i]
            d2 = dx * dx + dy * dy
            if d2 >= RAB_RANGE * RAB_RANGE:
                continue
            clear = True
            for k in range(R):
                if k == i or k == j:
                    continue
                wx = x[k] - x[i]
                wy = y[k] - y[i]
                s = (wx * dx + wy * dy) / d2
                if 0.0 < s < 1.0:
                    ex = wx - s * dx
                    ey = wy - s * dy
                    if ex * ex + ey * ey < r2:
                        clear = False
                        break
            if clear:
                for w in range(W):
                    if wall[w, 7] != 0.0:
                        ax = x[i] - wall[w, 0]
                        ay = y[i] - wall[w, 1]
                        lox = ax * wall[w, 2] - ay * wall[w, 3]
                        loy = ax * wall[w, 3] + ay * wall[w, 2]
                        lux = dx * wall[w, 2] - dy * wall[w, 3]
                        luy = dx * wall[w, 3] + dy * wall[w, 2]
                        enter, exit_ = _slab(lox, loy, lux, luy, wall[w, 4], wall[w, 5])
                        if enter <= exit_ and exit_ >= 0.0 and enter <= 1.0:
                            clear = False
                            break
            if not clear:
                continue
            d = math.sqrt(d2)
            weight = 1.0 / (d * (100.0 * d - (RAB_RANGE_OFFSET_CM - 1.0)))
            if loss[i, j] >= loss_p:  # i receives j's message
                received[i, j] = True
                nb[i] += 1
                ring[ring_slot, i, 0] += weight * (cs[i] * dx + sn[i] * dy)
                ring[ring_slot, i, 1] += weight * (-sn[i] * dx + cs[i] * dy)
            if loss[j, i] >= loss_p:  # j receives i's message
                received[j, i] = True
                nb[j] += 1
                ring[ring_slot, j, 0] -= weight * (cs[j] * dx + sn[j] * dy)
                ring[ring_slot, j, 1] -= weight * (-sn[j] * dx + cs[j] * dy)
    for i in range(R):
        vx = 0.0
        vy = 0.0
        for q in range(ring.shape[0]):
            vx += ring[q, i, 0]
            vy += ring[q, i, 1]
        rab[i, 0] = vx
        rab[i, 1] = vy


@njit(cache=True)
def _wheels_from_vector(dx, dy, wheels, i):
    length = math.sqrt(dx * dx + dy * dy)
    if length < 0.1:
        wheels[i, 0] = MAX_SPEED
        wheels[i, 1] = MAX_SPEED
    elif dy > 0.0:  # angle in (0, pi): turn left
        wheels[i, 0] = MAX_SPEED * dx / length
        wheels[i, 1] = MAX_SPEED
    else:
        wheels[i, 0] = MAX_SPEED
        wheels[i, 1] = MAX_SPEED * dx / length


@njit(cache=True)
def behave(state, entry, behaviour, coefs, rwm, prox, light, rab, turning, turn_steps, turn_left, u_turn,
           wheels, param_used, turning_row, ended_row, turns, n_turns):
    """The behaviour of each robot's current state sets its wheels (R, 2) for the next tick.

    Exploration's sub-state (turning, turn_steps, turn_left) is updated in place; it is reset on a
    state's entry step. u_turn (R,) in U(0, 1) draws the number of turning steps. param_used (S,)
    is set for a state whose parameter acted: an exploration turn began (its length is u_turn x
    rwm), or attraction or repulsion met a non-zero RaB vector (the only term alpha scales).
    Each turn that begins gets row n_turns[0] of turns: (state, its draw, turning ticks so far,
    0 while it goes on or if the robot left the state mid-turn, 1 once it ended, 2 if the robot
    then stayed a tick more in that state); turning_row (R,) is the row of each robot's current
    turn, ended_row (R,) that of a turn that ended at the last tick (-1: none). The caller keeps room
    for R more rows.
    """
    R = state.shape[0]
    for i in range(R):
        st = state[i]
        b = behaviour[st]
        px = 0.0
        py = 0.0
        for k in range(8):
            px += prox[i, k] * _CA[k]
            py += prox[i, k] * _SA[k]
        plen = math.sqrt(px * px + py * py)
        if plen > 1.0:
            px /= plen
            py /= plen
            plen = 1.0
        if ended_row[i] >= 0:  # the robot's last turn ended at the last tick: did it stay in that state?
            if not entry[i]:
                turns[ended_row[i], 3] = 2.0
            ended_row[i] = -1
        if entry[i]:
            turning[i] = False
        if b == 0:  # exploration
            if turning[i]:
                if turn_left[i]:
                    wheels[i, 0] = -MAX_SPEED
                    wheels[i, 1] = MAX_SPEED
                else:
                    wheels[i, 0] = MAX_SPEED
                    wheels[i, 1] = -MAX_SPEED
                turns[turning_row[i], 2] += 1.0
                turn_steps[i] -= 1
                if turn_steps[i] <= 0:
                    turning[i] = False
                    turns[turning_row[i], 3] = 1.0
                    ended_row[i] = turning_row[i]
            else:
                wheels[i, 0] = MAX_SPEED
                wheels[i, 1] = MAX_SPEED
                if px >= 0.0 and plen >= 0.1:
                    turning[i] = True
                    turn_steps[i] = int(u_turn[i] * rwm[st])
                    turn_left[i] = py < 0.0
                    param_used[st] = True
                    row = n_turns[0]
                    turns[row, 0] = st
                    turns[row, 1] = u_turn[i]
                    turns[row, 2] = 0.0
                    turns[row, 3] = 0.0
                    turning_row[i] = row
                    n_turns[0] = row + 1
        elif b == 1:  # stop
            wheels[i, 0] = 0.0
            wheels[i, 1] = 0.0
        else:
            lx = 0.0
            ly = 0.0
            bright = False
            for k in range(8):
                lx += light[i, k] * _CA[k]
                ly += light[i, k] * _SA[k]
                if light[i, k] > LIGHT_THRESHOLD:
                    bright = True
            if bright:
                llen = math.sqrt(lx * lx + ly * ly)
                if llen > 0.0:
                    lx /= llen
                    ly /= llen
                else:
                    lx = 1.0
                    ly = 0.0
            else:
                lx = 0.0
                ly = 0.0
            if (b == 4 or b == 5) and (rab[i, 0] != 0.0 or rab[i, 1] != 0.0):
                param_used[st] = True
            dx = coefs[st, 0] * lx + coefs[st, 1] * rab[i, 0] + coefs[st, 2] * px
            dy = coefs[st, 0] * ly + coefs[st, 1] * rab[i, 1] + coefs[st, 2] * py
            _wheels_from_vector(dx, dy, wheels, i)


@njit(cache=True)
def drive(wheels, gauss, noise, wheel_base, records, angle_col, vel_col, omega_col, robot_rows, control_rows,
          velocity, omega):
    """Wheel commands (R, 2) with noise (x (1 + noise * gauss)) to the physics write records.

    `velocity` (bodies, 2) and `omega` (bodies,) start as the bodies' current values (from the
    read `records`); the control bodies get the unicycle speed along the robot's current heading,
    the robots their angular velocity (right - left) / wheel base.
    """
    for r in range(records.shape[0]):
        velocity[r, 0] = records[r, vel_col]
        velocity[r, 1] = records[r, vel_col + 1]
        omega[r] = records[r, omega_col]
    for i in range(wheels.shape[0]):
        left = wheels[i, 0] * (1.0 + noise * gauss[i, 0])
        right = wheels[i, 1] * (1.0 + noise * gauss[i, 1])
        speed = 0.5 * (left + right)
        theta = records[robot_rows[i], angle_col]
        c = control_rows[i]
        velocity[c, 0] = speed * math.cos(theta)
        velocity[c, 1] = speed * math.sin(theta)
        omega[robot_rows[i]] = (right - left) / wheel_base
