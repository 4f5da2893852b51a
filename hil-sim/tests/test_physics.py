"""The motor model and body against thesis appendix A.2 (Figures A.4, A.5) and §5.2.4."""

import math
import random
import statistics

import pytest

from critter_sim.physics import (
    CURRENT_LIMIT,
    FAULT_CURRENT_LIMIT,
    SPEED_PER_UNIT,
    forward_kinematics,
    inverse_kinematics,
)
from critter_sim.simulator import Simulator


def test_forward_kinematics_inverts_inverse_kinematics():
    rng = random.Random(3)
    for _ in range(100):
        v = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-5, 5))
        back = forward_kinematics(*inverse_kinematics(*v))
        assert back == pytest.approx(v, abs=1e-12)


def test_equal_wheel_commands_spin_in_place():
    rims = inverse_kinematics(0.0, 0.0, 2.0)
    assert rims[0] == pytest.approx(rims[1]) == pytest.approx(rims[2])
    assert forward_kinematics(1.0, 1.0, 1.0)[:2] == pytest.approx((0.0, 0.0), abs=1e-12)


def _spin_from_rest(seed, command=10, ticks=100):
    sim = Simulator("lab", seed=seed)
    setpoints, speeds = [], []
    for _ in range(ticks):
        sim.step((command,) * 3)
        st = sim.true_state()
        setpoints.append([m.setpoint for m in st.motors])
        speeds.append(statistics.mean(m.speed for m in st.motors))
    return setpoints, speeds


def test_figure_a4_latency_and_ramp_up():
    """A spin command sent at tick 0 reaches the controller after 3-4 ticks (30-40 ms) and the
    average wheel speed reaches the command after about 45 ticks (Figure A.4)."""
    arrivals, traces = set(), []
    for seed in range(20):
        setpoints, speeds = _spin_from_rest(seed)
        for m in range(3):
            first = next(t + 1 for t, sp in enumerate(setpoints) if sp[m] != 0)
            arrivals.add(first)
        traces.append(speeds)
        # Nothing moves before the command has arrived.
        assert max(abs(s) for s in speeds[:3]) == 0.0
    assert arrivals == {3, 4}
    mean_trace = [statistics.mean(col) for col in zip(*traces, strict=True)]
    reached = next(t + 1 for t, s in enumerate(mean_trace) if s >= 0.95 * 10)
    assert 40 <= reached <= 50, reached
    # Still well short of the command half-way there: a ramp, not a jump.
    assert mean_trace[19] < 0.7 * 10


def test_stop_takes_up_to_300_ms():
    """From spinning at the thesis speed, a stop settles within 300 ms, but not at once (§5)."""
    for seed in range(5):
        sim = Simulator("lab", seed=seed)
        for _ in range(200):
            sim.step((10, 10, 10))
        omega0 = sim.true_state().omega
        settle = 0
        while abs(sim.true_state().omega) >= 0.05 * abs(omega0) and settle < 60:
            sim.step((0, 0, 0))
            settle += 1
        assert 10 <= settle <= 30, settle


def test_spinning_at_10_takes_a_little_under_3_s_per_revolution():
    """§5.2.4: at command 10 a full revolution takes a little less than 3 seconds."""
    sim = Simulator("lab", seed=2)
    for _ in range(200):
        sim.step((10, 10, 10))
    turned, prev = 0.0, sim.true_state().theta
    for _ in range(1000):
        sim.step((10, 10, 10))
        th = sim.true_state().theta
        turned += (th - prev + math.pi) % (2 * math.pi) - math.pi
        prev = th
    period = 10.0 / (turned / (2 * math.pi))
    assert 2.5 < period < 3.0, period


def _random_actions(hold_ticks, seed=0, ticks=3000):
    """Figure A.5: actions drawn from [0, -21, 21], switched every ``hold_ticks``."""
    sim = Simulator("lab", seed=seed)
    rng = random.Random(seed)
    action, peaks, peak, speeds = 0, [], 0.0, []
    for t in range(ticks):
        if t % hold_ticks == 0:
            peaks.append(peak)
            peak = 0.0
            action = rng.choice((0, -21, 21))
        sim.step((action,) * 3)
        s = abs(sim.true_state().motors[0].speed)
        speeds.append(s)
        peak = max(peak, s)
    reached = statistics.mean(p >= 0.95 * 21 for p in peaks[1:])
    return statistics.mean(speeds) / 21, reached


def test_figure_a5_time_scales():
    """10 ms actions barely cause a blip; 100 ms actions move the robot without reaching the
    commanded speed; 500 ms actions reach it."""
    blip, reached_10 = _random_actions(1)
    moves, reached_100 = _random_actions(10)
    full, reached_500 = _random_actions(50)
    assert blip < 0.05 and reached_10 == 0.0
    assert moves > 3 * blip and reached_100 < 0.05
    assert full > moves and reached_500 > 0.8


def test_a_wall_stops_the_body_and_the_current_limit_engages():
    sim = Simulator("lab", seed=4)
    sim.set_pose(x=1.5, y=0.6, heading_deg=90)
    # Facing north, drive backwards along the nose axis (world south) with wheels at the
    # thesis speed: current limiting engages when the wheels are driven but cannot turn.
    rims = inverse_kinematics(-10 * SPEED_PER_UNIT / math.sin(math.radians(60)), 0.0, 0.0)
    command = tuple(round(r / SPEED_PER_UNIT) for r in rims)
    assert sorted(command) == [-10, 0, 10]
    for _ in range(300):
        sim.step(command)
    st = sim.true_state()
    assert st.in_contact and st.y == pytest.approx(0.19, abs=1e-9)
    driven = [m for m, c in zip(st.motors, command, strict=True) if abs(c) >= 5]
    assert driven and all(m.current == CURRENT_LIMIT for m in driven)
    assert all(m.faults & FAULT_CURRENT_LIMIT for m in driven)
    assert all(abs(m.speed) < 0.5 * abs(m.setpoint) for m in driven)
    temps_pushing = [m.temperature_c for m in st.motors]
    free = Simulator("lab", seed=4)
    for _ in range(300):
        free.step((10, 10, 10))
    temps_free = [m.temperature_c for m in free.true_state().motors]
    # Motor temperature follows current.
    assert max(temps_pushing) > max(temps_free)


def _settle_ticks(flags):
    sim = Simulator("lab", seed=7)
    for _ in range(200):
        sim.step((10, 10, 10))
    omega0 = sim.true_state().omega
    ticks = 0
    while abs(sim.true_state().omega) >= 0.05 * abs(omega0):
        sim.step((0, 0, 0), flags)
        ticks += 1
    return ticks


def test_the_brake_flag_stops_sooner_than_a_zero_command():
    # The brake skips the soft start and the ramp; latency and the wheels' inertia remain.
    assert _settle_ticks((1, 1, 1)) < _settle_ticks((0, 0, 0))
    assert _settle_ticks((2, 2, 2)) == _settle_ticks((1, 1, 1))  # safety stop brakes too


def test_wheels_slip_more_when_accelerating():
    """The body turns less than the wheel speeds imply: a few percent when spinning steadily,
    more while the wheels accelerate."""
    sim = Simulator("lab", seed=8)
    ratios = []
    for t in range(200):
        sim.step((10, 10, 10))
        st = sim.true_state()
        implied = forward_kinematics(*(m.speed * SPEED_PER_UNIT for m in st.motors))[2]
        if abs(implied) > 0.3:
            ratios.append((t, st.omega / implied))
    accelerating = [r for t, r in ratios if t < 30]
    steady = [r for t, r in ratios if t > 150]
    assert 0.95 < statistics.mean(steady) < 0.99
    assert statistics.mean(accelerating) < statistics.mean(steady)


def test_one_packet_one_latency_for_the_three_wheels():
    """The three WheelCommands of a tick leave in one packet, so the three controllers get a
    new command on the same tick (3 or 4 ticks later), never on different ticks."""
    arrivals = set()
    for seed in range(20):
        setpoints, _ = _spin_from_rest(seed, ticks=10)
        firsts = {next(t + 1 for t, sp in enumerate(setpoints) if sp[m] != 0) for m in range(3)}
        assert len(firsts) == 1, (seed, firsts)
        arrivals |= firsts
    assert arrivals == {3, 4}


def _turn_deg(sim, commands):
    turned, prev = 0.0, sim.true_state().theta
    for c in commands:
        sim.step((c, c, c))
        th = sim.true_state().theta
        turned += (th - prev + math.pi) % (2 * math.pi) - math.pi
        prev = th
    return math.degrees(turned)


def test_appendix_a5_actions_switched_every_10_ms_leave_the_robot_sitting_still():
    """Appendix A.5: with actions switched every 10 ms "the robot sat still, because the
    critterbot does not have enough time to attain any speed". The yardstick for "still" is
    what a single 500 ms SPIN LEFT from rest turns (the time scale at which A.5's robot does
    reach its speed): 60 s of LEFT/RIGHT switched every tick must turn less than that one
    action, from rest, from spinning (after its stop has run out) and in random order."""
    one_action = _turn_deg(Simulator("lab", seed=1), [10] * 50 + [0] * 100)
    assert one_action > 20.0  # the yardstick itself moves the robot
    alternating = [10 if t % 2 == 0 else -10 for t in range(6000)]
    for seed in (1, 2, 3):
        assert abs(_turn_deg(Simulator("lab", seed=seed), alternating)) < one_action
        spinning = Simulator("lab", seed=seed)
        _turn_deg(spinning, [10] * 200 + alternating[:100])  # spin, then switch; it stops
        assert abs(_turn_deg(spinning, alternating[100:])) < one_action
        rng = random.Random(seed)
        shuffled = [rng.choice((10, -10)) for _ in range(6000)]
        assert abs(_turn_deg(Simulator("lab", seed=seed), shuffled)) < one_action


def test_the_dock_is_solid_as_the_ir_rays_see_it():
    # lab: the dock's box spans x 2.25..2.55, y 2.375..2.525 (centre (2.4, 2.45), 0.30 wide,
    # 0.15 deep, facing south). Start below it facing north and drive forward (world north).
    sim = Simulator("lab", seed=4)
    sim.set_pose(x=2.4, y=1.95, heading_deg=90)
    rims = inverse_kinematics(10 * SPEED_PER_UNIT / math.sin(math.radians(60)), 0.0, 0.0)
    command = tuple(round(r / SPEED_PER_UNIT) for r in rims)
    for _ in range(120):
        sim.step(command)
    st = sim.true_state()
    # The body's disc (radius 0.19) rests against the dock's south face, not inside the box
    # and not at the north wall behind it.
    assert st.in_contact and st.y == pytest.approx(2.375 - 0.19, abs=1e-6)
    assert st.x == pytest.approx(2.4, abs=0.05)
    driven = [m for m, c in zip(st.motors, command, strict=True) if abs(c) >= 5]
    assert driven and all(m.faults & FAULT_CURRENT_LIMIT for m in driven)


def test_a_body_beside_the_dock_slides_along_it():
    # Driving north-east past the dock's south-west corner: the body is deflected, not
    # stopped, and never overlaps the box.
    from critter_sim.physics import BODY_RADIUS, Box

    sim = Simulator("lab", seed=5)
    box = Box(2.4, 2.45, math.radians(270), 0.30, 0.15)
    sim.set_pose(x=1.9, y=1.9, heading_deg=45)
    rims = inverse_kinematics(8 * SPEED_PER_UNIT / math.sin(math.radians(60)), 0.0, 0.0)
    command = tuple(round(r / SPEED_PER_UNIT) for r in rims)
    for _ in range(400):
        sim.step(command)
        st = sim.true_state()
        assert box.push_out(st.x, st.y, BODY_RADIUS - 1e-9) is None, (st.x, st.y)
    assert st.y > 2.0  # it reached the dock's height range or the wall


def test_a_pose_on_the_dock_goes_beside_it():
    from critter_sim.physics import BODY_RADIUS, Box

    sim = Simulator("lab", seed=6)
    box = Box(2.4, 2.45, math.radians(270), 0.30, 0.15)
    for x, y in ((2.4, 2.45), (2.3, 2.4), (2.55, 2.5), (2.2, 2.3)):
        sim.set_pose(x=x, y=y, heading_deg=0)
        st = sim.true_state()
        assert box.push_out(st.x, st.y, BODY_RADIUS - 1e-9) is None, (x, y, st.x, st.y)
        assert BODY_RADIUS <= st.x <= 3.0 - BODY_RADIUS and BODY_RADIUS <= st.y <= 2.6 - BODY_RADIUS


def test_a_box_pushes_a_disc_out_along_its_nearest_face():
    from critter_sim.physics import Box

    # A box turned 30°: in its own frame depth 0.4 (x), width 0.2 (y).
    f = math.radians(30)
    box = Box(1.0, 1.0, f, 0.2, 0.4)
    c, s = math.cos(f), math.sin(f)

    def world(lx, ly):
        return 1.0 + c * lx - s * ly, 1.0 + s * lx + c * ly

    # Clear of the box: None.
    assert box.push_out(*world(0.5, 0.0), 0.25) is None
    # Overlapping its +x face: out to touch it, normal along the box's +x.
    x, y, nx, ny = box.push_out(*world(0.3, 0.05), 0.25)
    assert (x, y) == pytest.approx(world(0.45, 0.05))
    assert (nx, ny) == pytest.approx((c, s))
    # Near a corner: out along the line from the corner.
    x, y, nx, ny = box.push_out(*world(0.25, 0.15), 0.1)
    d = math.hypot(0.05, 0.05)
    assert (x, y) == pytest.approx(world(0.2 + 0.05 / d * 0.1, 0.1 + 0.05 / d * 0.1))
    # Centre inside, nearer the -y face (width): leaves through it.
    x, y, nx, ny = box.push_out(*world(0.0, -0.08), 0.1)
    assert (x, y) == pytest.approx(world(0.0, -0.2))
    assert (nx, ny) == pytest.approx((s, -c))


def test_poses_and_driving_stay_clear_of_a_turned_dock_in_a_corner():
    # A dock turned 37° near the south-west corner leaves some of its sides against the walls:
    # a pose on it must go to a side that is free, and a body driven around it never enters
    # it or a wall.
    import dataclasses

    from critter_sim.physics import BODY_RADIUS, Box
    from critter_sim.scenario import load_scenario

    sc = load_scenario("dock-south")
    dock = dataclasses.replace(sc.dock, x=0.6, y=0.15, facing_deg=37)
    box = Box(0.6, 0.15, math.radians(37), dock.width, dock.depth)
    sim = Simulator(dataclasses.replace(sc, dock=dock), seed=3)
    w, h = sc.pen.width, sc.pen.height

    def fine(x, y):
        inside = BODY_RADIUS - 1e-9 <= x <= w - BODY_RADIUS + 1e-9
        inside = inside and BODY_RADIUS - 1e-9 <= y <= h - BODY_RADIUS + 1e-9
        return inside and box.push_out(x, y, BODY_RADIUS - 1e-6) is None

    for i in range(21):
        for j in range(11):
            sim.set_pose(x=1.2 * i / 20, y=0.8 * j / 10, heading_deg=0)
            assert fine(sim.body.x, sim.body.y), (i, j, sim.body.x, sim.body.y)
    rng = random.Random(8)
    sim.set_pose(x=0.9, y=0.6, heading_deg=200)
    contact = 0
    for t in range(1500):
        if t % 40 == 0:
            command = tuple(rng.randint(-25, 25) for _ in range(3))
        sim.step(command)
        contact += sim.body.in_contact
        assert fine(sim.body.x, sim.body.y), (t, sim.body.x, sim.body.y)
    assert contact > 50  # it did meet the dock or the walls


def test_a_pose_on_a_dock_that_nearly_fills_a_small_pen_goes_to_the_free_place_nearest():
    """Where none of the dock's sides or corners has room inside the walls, the pose goes to
    the nearest free place of the pen, not into the dock (where it stayed, wheels spinning)."""
    import dataclasses

    from critter_sim.physics import BODY_RADIUS, Box
    from critter_sim.scenario import Pen, Pose, load_scenario

    sc = load_scenario("lab")
    sc = dataclasses.replace(
        sc, pen=Pen(0.6, 0.8), start=Pose(0.27, 0.243, sc.start.heading_deg),
        dock=dataclasses.replace(sc.dock, x=0.5115, y=0.5028, facing_deg=299.65, width=0.2691,
                                 depth=0.356),
    )  # fmt: skip
    box = Box(0.5115, 0.5028, math.radians(299.65), 0.2691, 0.356)
    sim = Simulator(sc, seed=1)
    sim.set_pose(x=0.41, y=0.61, heading_deg=0)
    x, y = sim.body.x, sim.body.y
    assert box.push_out(x, y, BODY_RADIUS - 1e-6) is None, (x, y)
    # The nearest: no free place of a finer grid is nearer by more than the grid's diagonal.
    r = BODY_RADIUS
    free = [
        (i / 200, j / 200)
        for i in range(121)
        for j in range(161)
        if r <= i / 200 <= 0.6 - r and r <= j / 200 <= 0.8 - r
        and box.push_out(i / 200, j / 200, r) is None
    ]  # fmt: skip
    best = min(math.hypot(px - 0.41, py - 0.61) for px, py in free)
    assert math.hypot(x - 0.41, y - 0.61) <= best + 0.015
    for _ in range(300):
        sim.step((25, -25, 0))
        assert box.push_out(sim.body.x, sim.body.y, BODY_RADIUS - 1e-6) is None
