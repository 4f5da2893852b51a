"""Robot physics: a rigid body (x, y, theta) on three omni wheels and three motor controllers.

Units: metres, radians, seconds; wheel speeds and commands in Critterbot units (-25..25).
One call of :meth:`Body.advance` is one 10 ms tick. Everything is plain floats because the
per-tick work is a handful of numbers and Python's ``math`` beats small numpy arrays here.

The motor model follows thesis appendix A.2 (Figure A.4): a command reaches the controller
30-40 ms after it is sent; the controller then holds its drive for a few ticks, ramps it to the
new set point over about 8 ticks, and the wheel speed follows the drive with a lag, reaching the
command about 45 ticks after it was sent. A stop settles within 300 ms at the thesis speed (§5).
Starting or stopping begins with a soft start (the output held near zero), a reversal cuts the
output before ramping, and a wheel at rest has static friction; together they make actions
switched every 10 ms leave the robot sitting still (A.5), while 100 ms actions move it without
reaching speed and 500 ms actions reach it (Figure A.5).

The three WheelCommands of a tick travel in one packet and share one latency. Each controller
is a closed-loop velocity controller: it follows its own reference model of the shaped set
point with feedforward and PI feedback on its encoder speed. The motors differ in speed per
unit of output (gain 1 +- 1.5%) and each has its own speed ripple; the integral term removes
the gain error in steady state, so a wheel's position stays within a bounded error of its
reference model and the three wheels of a spinning robot travel the same distance. What is
left to move the body is that bounded error as the body turns; hil-sim/README.md derives and
measures the drift it leaves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from critter_protocol import bus as protocol_bus

DT = 0.01  # s per tick: the sensor node samples at 100 Hz (appendix A.1)

BODY_RADIUS = 0.19  # m, the collision disc
WHEEL_RADIUS_FROM_CENTRE = 0.15  # m, from the body centre to each wheel's contact point
# Wheels sit at 60, 180 and 300 degrees from the nose, so the nose is between wheels 0 and 2.
WHEEL_ANGLES = tuple(math.radians(60.0 + 120.0 * i) for i in range(3))
# Rim speed per command unit, chosen so that spinning at 10 takes a little under 3 s per
# revolution with the nominal slip (§5.2.4): 2*pi*0.15 m / 2.8 s / 10 / (1 - slip).
SPEED_PER_UNIT = 2.0 * math.pi * WHEEL_RADIUS_FROM_CENTRE / 2.8 / 10.0 / 0.97
COMMAND_LIMIT = protocol_bus.WHEEL_COMMAND_LIMIT

# Controller timing, in ticks (A.2).
# The three WheelCommands of a tick leave in one packet, so they share one latency draw.
LATENCY_TICKS = (3, 4)  # a command takes 30 or 40 ms to reach the controllers
HOLD_TICKS = 3  # "the controller ... limits the commands for a few timesteps"
SOFT_START = 2.0  # units: the output limit while holding after a start, stop or reversal
RAMP_TICKS = 8  # "about 8 timesteps later the full motor command is reached"
TAU_SPEED_UP = 11.5  # ticks: lag of wheel speed behind drive when speeding up
TAU_SPEED_DOWN = 5.0  # ticks: braking is quicker, so a stop from 10 settles within 300 ms
STICTION = 5.0  # units of drive a wheel at rest needs before it breaks loose
REST_SPEED = 0.05  # units: below this, under a drive below STICTION, friction stops the wheel
# Closed-loop velocity control, per tick (see Body.advance): the motor reaches its speed per
# unit of output with a 40 ms lag; the controller adds KP per unit of speed error and KI per
# unit-tick of position error (the integral of the speed error), clamped against wind-up.
MOTOR_TAU = 4.0
KP = 1.0
KI = 0.1
POSITION_ERROR_LIMIT = 30.0
SLIP = 0.03  # nominal fraction of wheel motion lost to slip
SLIP_PER_ACCEL = 0.004  # extra slip per unit/tick of wheel acceleration
RIPPLE_DECAY = 0.94  # the PID's trouble holding speed: an AR(1) disturbance on the speed
RIPPLE_SD = 0.12  # units per tick at full drive

# The controllers' command watchdog: a controller that has had no WheelCommand for this long
# stops its wheel by itself (brakes to a zero set point), as real motor controllers do when
# their host goes quiet. In real time it counts simulated ticks (0.5 s of robot time). In
# lockstep simulated time waits for the firmware, so the runner measures the silence on its
# wall clock while it waits (robot_bus.BusRunner); that wait includes the firmware's own
# compute time, which under QEMU's emulation reaches several hundred ms for one tick (a
# GetStatus), so lockstep allows 2 s: a firmware that is slow but alive never trips it, and a
# lockstep run stays deterministic.
WATCHDOG_S = 0.5
WATCHDOG_TICKS = round(WATCHDOG_S / DT)
LOCKSTEP_WATCHDOG_S = 2.0

# Electrical model (raw current counts).
CURRENT_IDLE = 4.0
CURRENT_PER_SPEED = 1.4  # friction: current per unit of steady speed
CURRENT_PER_ERROR = 12.0  # torque to accelerate: current per unit of (drive - speed)
CURRENT_LIMIT = 110.0  # the controller limits current; against a wall it sits here
# Motor temperature follows I^2 with a slow time constant.
TEMP_TAU_S = 90.0
TEMP_PER_I2 = 3.3e-3  # degC of steady rise per count^2: +1 degC spinning, +40 degC limited
OVERTEMP_C = 75.0

# MotorStatus fault bits and WheelCommand flag bits, as the robot bus defines them.
FAULT_CURRENT_LIMIT = protocol_bus.MOTOR_FAULT_CURRENT_LIMIT
FAULT_OVERTEMP = protocol_bus.MOTOR_FAULT_OVERTEMP
FAULT_CONTROLLER = protocol_bus.MOTOR_FAULT_CONTROLLER
FLAG_BRAKE = protocol_bus.WHEEL_FLAG_BRAKE
FLAG_SAFETY_STOP = protocol_bus.WHEEL_FLAG_SAFETY_STOP


def inverse_kinematics(vx: float, vy: float, omega: float) -> tuple[float, float, float]:
    """Rim speeds (m/s) of the three wheels for a body velocity in the body frame."""
    r = WHEEL_RADIUS_FROM_CENTRE
    return tuple(  # type: ignore[return-value]
        -math.sin(b) * vx + math.cos(b) * vy + r * omega for b in WHEEL_ANGLES
    )


def forward_kinematics(v0: float, v1: float, v2: float) -> tuple[float, float, float]:
    """Body velocity (vx, vy in the body frame, omega) from the three rim speeds (m/s).

    The exact inverse of :func:`inverse_kinematics`: with wheels 120 degrees apart,
    sum(sin^2) = sum(cos^2) = 3/2 and the cross terms vanish.
    """
    s0, s1, s2 = _SIN
    c0, c1, c2 = _COS
    vx = -(2.0 / 3.0) * (s0 * v0 + s1 * v1 + s2 * v2)
    vy = (2.0 / 3.0) * (c0 * v0 + c1 * v1 + c2 * v2)
    omega = (v0 + v1 + v2) / (3.0 * WHEEL_RADIUS_FROM_CENTRE)
    return vx, vy, omega


_SIN = tuple(math.sin(b) for b in WHEEL_ANGLES)
_COS = tuple(math.cos(b) for b in WHEEL_ANGLES)


@dataclass
class Motor:
    """One motor and its controller. Speeds and drive in command units."""

    gain: float = 1.0  # the motor's speed per unit of controller output (1 +- 1.5%)
    setpoint: float = 0.0  # the command the controller is working towards
    drive: float = 0.0  # the controller's shaped set point
    model: float = 0.0  # the controller's reference model: the speed it means the wheel to have
    position_error: float = 0.0  # integral of (model - speed), unit-ticks (the PI's I state)
    ramp_from: float = 0.0
    ramp_age: int = 1_000  # ticks since the set point last changed
    speed: float = 0.0
    ripple: float = 0.0
    current: float = CURRENT_IDLE
    temperature_c: float = 20.0
    faults: int = 0
    silent: bool = False  # an injected controller fault: no status frames, the motor coasts
    last_sent: tuple[int, int] = (0, 0)  # (command, flags) last queued
    apply_tick: int = 0  # tick at which the latest queued command takes effect
    pending: list | None = None  # [(apply_tick, command, flags)], oldest first


class Box:
    """A solid box on the floor (the dock): centre (x, y), its depth along ``facing``
    (radians, counter-clockwise from world +x) and its width across."""

    def __init__(self, x: float, y: float, facing: float, width: float, depth: float) -> None:
        self.x, self.y = x, y
        self.c, self.s = math.cos(facing), math.sin(facing)
        self.half_depth, self.half_width = depth / 2.0, width / 2.0
        # A body centre farther than this from the box's centre is clear of it.
        self.body_reach2 = (math.hypot(depth / 2.0, width / 2.0) + BODY_RADIUS) ** 2

    def push_out(self, px: float, py: float, r: float) -> tuple[float, float, float, float] | None:
        """Where a disc of radius ``r`` centred at (px, py) that overlaps the box goes to touch
        it from outside, and the box's outward normal there: (x, y, nx, ny); None when the
        disc is clear of the box. A centre inside the box leaves by its nearest face."""
        c, s = self.c, self.s
        ox, oy = px - self.x, py - self.y
        lx, ly = c * ox + s * oy, -s * ox + c * oy
        hd, hw = self.half_depth, self.half_width
        qx, qy = min(max(lx, -hd), hd), min(max(ly, -hw), hw)
        ex, ey = lx - qx, ly - qy
        d2 = ex * ex + ey * ey
        if d2 >= r * r:
            return None
        if d2 > 0.0:
            d = math.sqrt(d2)
            nlx, nly = ex / d, ey / d
            lx, ly = qx + nlx * r, qy + nly * r
        elif hd - abs(lx) <= hw - abs(ly):
            nlx, nly = math.copysign(1.0, lx), 0.0
            lx = nlx * (hd + r)
        else:
            nlx, nly = 0.0, math.copysign(1.0, ly)
            ly = nly * (hw + r)
        return (
            self.x + c * lx - s * ly,
            self.y + s * lx + c * ly,
            c * nlx - s * nly,
            s * nlx + c * nly,
        )

    def exits(self, px: float, py: float, r: float) -> list[tuple[float, float]]:
        """Places where a disc of radius ``r`` at (px, py) could go to clear the box: straight
        out through each face, and out past each corner, nearest first."""
        c, s = self.c, self.s
        ox, oy = px - self.x, py - self.y
        lx, ly = c * ox + s * oy, -s * ox + c * oy
        ax, ay = self.half_depth + r, self.half_width + r
        local = [(ax, ly), (-ax, ly), (lx, ay), (lx, -ay)]
        local += [(sx * ax, sy * ay) for sx in (1.0, -1.0) for sy in (1.0, -1.0)]
        local.sort(key=lambda q: (q[0] - lx) ** 2 + (q[1] - ly) ** 2)
        return [(self.x + c * qx - s * qy, self.y + s * qx + c * qy) for qx, qy in local]


class Body:
    """The robot's rigid body in the pen, with its three motors. The pen's walls and the
    dock (a solid box, as the IR distance rays see it) stop it."""

    def __init__(self, pen_width: float, pen_height: float, gains: tuple[float, ...],
                 ambient_c: float = 20.5, dock: Box | None = None) -> None:  # fmt: skip
        self.ambient_c = ambient_c  # the motors cool towards room temperature
        self.pen_width = pen_width
        self.pen_height = pen_height
        self.dock = dock
        self.x = self.y = self.theta = 0.0
        self.vx = self.vy = self.omega = 0.0  # world-frame linear velocity, yaw rate
        self.ax_body = self.ay_body = 0.0  # body-frame acceleration of the last tick
        self.in_contact = False
        self.motors = [Motor(gain=g, pending=[]) for g in gains]

    def inside_walls(self, x: float, y: float) -> tuple[float, float]:
        r = BODY_RADIUS
        return min(max(x, r), self.pen_width - r), min(max(y, r), self.pen_height - r)

    def _nearest_free(self, x: float, y: float, step: float = 0.01) -> tuple[float, float]:
        """The place inside the walls and clear of the dock nearest (x, y), on a grid of
        ``step`` (coarser in a pen of more than 400 steps a side); (x, y) if there is none."""
        r = BODY_RADIUS
        nx = max(1, int((self.pen_width - 2 * r) / step))
        ny = max(1, int((self.pen_height - 2 * r) / step))
        while nx * ny > 160_000:
            nx, ny = max(1, nx // 2), max(1, ny // 2)
        sx = (self.pen_width - 2 * r) / nx
        sy = (self.pen_height - 2 * r) / ny
        free = (
            (r + i * sx, r + j * sy)
            for i in range(nx + 1)
            for j in range(ny + 1)
            if self.clear_of_dock(r + i * sx, r + j * sy)
        )
        return min(free, key=lambda p: (p[0] - x) ** 2 + (p[1] - y) ** 2, default=(x, y))

    def clear_of_dock(self, x: float, y: float) -> bool:
        return self.dock is None or self.dock.push_out(x, y, BODY_RADIUS) is None

    def set_pose(self, x: float, y: float, theta: float, at_rest: bool = True) -> None:
        """Moves the body to (x, y) heading ``theta``, clamped inside the walls and outside
        the dock: a pose on the dock goes to the nearest place beside it that is inside the
        walls too (a dock near a wall can leave only some of its sides free). Where none of
        the dock's sides and corners has room (a dock that nearly fills a small pen), it goes
        to the nearest free place of a 1 cm grid over the pen."""
        self.x, self.y = self.inside_walls(x, y)
        out = None if self.dock is None else self.dock.push_out(self.x, self.y, BODY_RADIUS)
        if out is not None:
            for cx, cy in [out[:2], *self.dock.exits(self.x, self.y, BODY_RADIUS)]:
                cx, cy = self.inside_walls(cx, cy)
                if self.clear_of_dock(cx, cy):
                    self.x, self.y = cx, cy
                    break
            else:
                self.x, self.y = self._nearest_free(self.x, self.y)
        self.theta = math.atan2(math.sin(theta), math.cos(theta))
        if at_rest:
            self.vx = self.vy = self.omega = 0.0
            for m in self.motors:
                m.setpoint = m.drive = m.ramp_from = m.speed = m.ripple = 0.0
                m.model = m.position_error = 0.0
                m.ramp_age = 1_000
                m.pending.clear()
                m.last_sent = (0, 0)

    def command(self, tick: int, motor: int, command: int, flags: int, latency: int) -> None:
        """Queue a wheel command received at ``tick``; it takes effect ``latency`` ticks later."""
        m = self.motors[motor]
        if (command, flags) == m.last_sent:
            return
        m.last_sent = (command, flags)
        # Commands keep their order even when the latency jitters.
        m.apply_tick = max(tick + latency, m.apply_tick)
        m.pending.append((m.apply_tick, command, flags))

    def watchdog_stop(self, motor: int) -> None:
        """Controller ``motor``'s command watchdog expired: drop queued commands and brake to a
        zero set point at once; the next WheelCommand, whatever it is, takes effect again."""
        m = self.motors[motor]
        m.pending.clear()
        m.setpoint = m.drive = m.ramp_from = 0.0
        m.ramp_age = HOLD_TICKS + RAMP_TICKS
        m.last_sent = (COMMAND_LIMIT + 1, 0)  # no command equals this one
        m.apply_tick = 0

    def advance(self, tick: int, noise: list[float]) -> None:
        """Simulate the 10 ms from ``tick`` to ``tick + 1``; ``noise`` holds 3 N(0,1) draws."""
        rims = [0.0, 0.0, 0.0]
        accels = [0.0, 0.0, 0.0]
        for i, m in enumerate(self.motors):
            pending = m.pending
            while pending and pending[0][0] <= tick + 1:  # in effect at tick + 1
                _, command, flags = pending.pop(0)
                if flags & (FLAG_BRAKE | FLAG_SAFETY_STOP):
                    # Brake or safety stop: drive off at once, no hold and no ramp.
                    m.setpoint = m.drive = m.ramp_from = 0.0
                    m.ramp_age = HOLD_TICKS + RAMP_TICKS
                    continue
                target = float(command)
                if target != m.setpoint:
                    start = m.drive
                    if start * target < 0.0:
                        # Reversing: the controller first cuts its output, then ramps.
                        start = 0.0
                    elif start * target == 0.0:
                        # Starting or stopping: the controller first limits its output (soft
                        # start), then ramps to the new set point.
                        start = min(max(start, -SOFT_START), SOFT_START)
                    m.ramp_from, m.setpoint, m.ramp_age = start, target, 0
            if m.silent:
                m.setpoint = m.drive = m.ramp_from = 0.0
            # Hold, then ramp linearly to the set point (A.2).
            m.ramp_age += 1
            k = m.ramp_age - HOLD_TICKS
            if k <= 0:
                m.drive = m.ramp_from
            elif k >= RAMP_TICKS:
                m.drive = m.setpoint
            else:
                m.drive = m.ramp_from + (m.setpoint - m.ramp_from) * (k / RAMP_TICKS)
            # The controller's reference model: the speed it means the wheel to have, lagging
            # its shaped set point (Figure A.4), quicker when braking.
            model = m.model
            speeding_up = abs(m.drive) > abs(model) and m.drive * model >= 0.0
            tau = TAU_SPEED_UP if speeding_up else TAU_SPEED_DOWN
            # What the controller still has to do (its set point against the wheel, plus its
            # integral term) sets the torque and so the current.
            error = m.drive - m.speed + KI * m.position_error
            demand = (
                CURRENT_IDLE + CURRENT_PER_SPEED * abs(m.speed) + CURRENT_PER_ERROR * abs(error)
            )
            limit = 1.0
            if m.silent:
                m.current = 0.0
                m.faults &= ~FAULT_CURRENT_LIMIT
            elif demand > CURRENT_LIMIT:
                # Current limiting: torque, and so acceleration, is capped.
                limit = CURRENT_LIMIT / demand
                m.current = CURRENT_LIMIT
                m.faults |= FAULT_CURRENT_LIMIT
            else:
                m.current = demand
                m.faults &= ~FAULT_CURRENT_LIMIT
            model_tp1 = model + (m.drive - model) / tau * limit
            drive_level = min(1.0, abs(m.drive) / 5.0)
            m.ripple = RIPPLE_DECAY * m.ripple + RIPPLE_SD * drive_level * noise[i]
            if m.silent:
                # A dead controller drives nothing: the wheel coasts, only friction slows it.
                speed = m.speed - m.speed / (3.0 * TAU_SPEED_UP)
                model_tp1, m.position_error = speed, 0.0
            elif abs(m.speed) < REST_SPEED and abs(m.drive) < STICTION:
                # Static friction holds a wheel at rest against a small drive, and the
                # controller's deadband keeps its output off; this is why actions switched
                # every 10 ms leave the robot sitting still (appendix A.5).
                speed = model_tp1 = m.ripple = m.position_error = 0.0
            else:
                # Closed-loop velocity control (PI on the encoder speed, with feedforward of
                # the reference model through the nominal motor lag). The motor delivers
                # ``gain`` speed per unit of output, so feedforward alone would leave the
                # steady speed off by (gain - 1); the integral of the tracking error (the
                # wheel's position error against the model) removes that, leaving a lag of
                # model * (1 - gain) / (gain * KI) unit-ticks while spinning.
                u = (model + MOTOR_TAU * (model_tp1 - model)
                     + KP * (model - m.speed) + KI * m.position_error)  # fmt: skip
                accel = (m.gain * u - m.speed) / MOTOR_TAU * limit
                speed = m.speed + accel + m.ripple * (1.0 - RIPPLE_DECAY)
                # A wheel slowing through zero under a small drive stops and sticks.
                if speed * m.speed < 0.0 and abs(m.drive) < STICTION:
                    speed = model_tp1 = m.position_error = 0.0
                else:
                    pe = m.position_error + model_tp1 - speed
                    m.position_error = min(max(pe, -POSITION_ERROR_LIMIT), POSITION_ERROR_LIMIT)
            dspeed = speed - m.speed
            m.speed, m.model = speed, model_tp1
            accels[i] = dspeed
            rims[i] = m.speed * SPEED_PER_UNIT
            # Temperature follows current with a first-order lag.
            steady = self.ambient_c + TEMP_PER_I2 * m.current * m.current
            m.temperature_c += (steady - m.temperature_c) * (DT / TEMP_TAU_S)
            if m.temperature_c > OVERTEMP_C:
                m.faults |= FAULT_OVERTEMP
            else:
                m.faults &= ~FAULT_OVERTEMP
            m.faults = (m.faults | FAULT_CONTROLLER) if m.silent else (m.faults & ~FAULT_CONTROLLER)

        slip = SLIP + SLIP_PER_ACCEL * (abs(accels[0]) + abs(accels[1]) + abs(accels[2]))
        grip = 1.0 - min(slip, 0.5)
        bvx, bvy, omega = forward_kinematics(rims[0] * grip, rims[1] * grip, rims[2] * grip)
        c, s = math.cos(self.theta), math.sin(self.theta)
        vx = c * bvx - s * bvy
        vy = s * bvx + c * bvy
        # Walls stop the body: remove the velocity component into a wall it touches.
        r = BODY_RADIUS
        nx = self.x + vx * DT
        ny = self.y + vy * DT
        blocked = False
        if nx < r:
            nx, blocked = r, True
            vx = max(vx, 0.0)
        elif nx > self.pen_width - r:
            nx, blocked = self.pen_width - r, True
            vx = min(vx, 0.0)
        if ny < r:
            ny, blocked = r, True
            vy = max(vy, 0.0)
        elif ny > self.pen_height - r:
            ny, blocked = self.pen_height - r, True
            vy = min(vy, 0.0)
        # So does the dock: the body is put back against it and loses its velocity into it.
        dock = self.dock
        if (
            dock is not None
            and (nx - dock.x) ** 2 + (ny - dock.y) ** 2 < dock.body_reach2
            and (out := dock.push_out(nx, ny, r)) is not None
        ):
            nx, ny, n_x, n_y = out
            nx, ny = self.inside_walls(nx, ny)
            into = vx * n_x + vy * n_y
            if into < 0.0:
                vx, vy = vx - into * n_x, vy - into * n_y
            if not self.clear_of_dock(nx, ny):
                # Wedged between the dock and a wall: it stays where it was (clear of both).
                nx, ny, vx, vy = self.x, self.y, 0.0, 0.0
            blocked = True
        self.in_contact = blocked
        if blocked:
            # The tyres grip in their drive direction, so a blocked body holds its wheels back:
            # each wheel is pulled to the speed the allowed motion implies, and its current rises.
            bvx2 = c * vx + s * vy
            bvy2 = -s * vx + c * vy
            allowed = inverse_kinematics(bvx2, bvy2, omega)
            for i, m in enumerate(self.motors):
                m.speed = allowed[i] / (SPEED_PER_UNIT * grip)
        nvx_b = (c * (vx - self.vx) + s * (vy - self.vy)) / DT
        nvy_b = (-s * (vx - self.vx) + c * (vy - self.vy)) / DT
        self.ax_body, self.ay_body = nvx_b, nvy_b
        self.x, self.y = nx, ny
        self.vx, self.vy, self.omega = vx, vy, omega
        th = self.theta + omega * DT
        if th > math.pi:
            th -= 2.0 * math.pi
        elif th < -math.pi:
            th += 2.0 * math.pi
        self.theta = th
