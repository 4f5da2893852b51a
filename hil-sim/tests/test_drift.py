"""The spinning robot stays where it is (§5.2.2: "it will stay in relatively the same
location"), within a drift bound derived from the motor-controller model."""

import math

import pytest

from critter_sim import physics
from critter_sim.drift import thesis_drift
from critter_sim.oracle import SPIN_SPEED
from critter_sim.simulator import Simulator

DECISIONS = 5_000  # 500 s of robot time per run; make bench runs 100,000

# Rim metres per unit-tick of wheel position error (a wheel one command unit fast for 10 ms).
UNIT_TICK_M = physics.SPEED_PER_UNIT * physics.DT * (1.0 - physics.SLIP)
# Spin rate at the thesis speed, rad per tick: all three rims at the same speed turn the body.
OMEGA = SPIN_SPEED * UNIT_TICK_M / physics.WHEEL_RADIUS_FROM_CENTRE
AXES = [(-math.sin(b), math.cos(b)) for b in physics.WHEEL_ANGLES]


def _body_offset(position_errors):
    """J P as a complex number x + i y in the body frame (m): the displacement that wheel
    position errors P (unit-ticks) mean through the forward kinematics' linear part, (2/3) *
    the sum of P_i along wheel i's axis."""
    total = sum(complex(*axis) * p for axis, p in zip(AXES, position_errors, strict=True))
    return (2.0 / 3.0) * UNIT_TICK_M * total


def drift_bound(result):
    """The displacement the controller model predicts for the gain lag, plus three times the
    rms the ripple adds (derivation).

    Each controller holds its wheel at a position error P_i (unit-ticks) from the reference
    model the three controllers share (one packet, one latency), so wheel i's rim is at the
    shared reference position minus P_i. The body's displacement, written with headings as
    complex numbers e^{i theta}, is D = -[e^{i theta} J P] + sum_t (e^{i theta_tp1} -
    e^{i theta_t}) J P_t: only P moves the body, and only as the body turns.
    - gain: at reference speed s the integral term settles where g_i (s + KI P_i) = s, so
      P_i = s c_i with c_i = (1 - g_i) / (g_i KI), fixed in the body frame, and the sum is
      lag_sweep * J c (lag_sweep = sum_t s_t (e^{i theta_tp1} - e^{i theta_t})). This is the
      settled lag; while the loop settles |P| is smaller, so the true figure is below it.
    - ripple: the AR(1) ripple enters the speed as w = (1 - a) r with sd
      RIPPLE_SD sqrt((1 - a) / (1 + a)); the integral term balances it at
      P = w MOTOR_TAU / KI (quasi-static, an over-estimate as the loop is as fast as the
      ripple), independent per wheel, so E|J P|^2 = (4/9) 3 sd(P)^2. Correlated over
      tau_c = 1 / (1 - a) ticks while the body turns at omega, it adds a random walk of
      E|D|^2 = E|J P|^2 2 tau_c omega (total angle turned) (plus the chord of each segment,
      4 sin^2(dtheta_k / 2) E|J P|^2, for the part that outlasts a segment). For a 2-D
      Gaussian, P(|D| > 3 rms) = exp(-9) ~ 1e-4.
    - the boundary term: |J P| at the end, at most the settled gain lag's |J c| s plus
      three ripple sd.
    """
    s = SPIN_SPEED
    jc = _body_offset([(1.0 - g) / (g * physics.KI) for g in result.gains])
    gain_part = abs(result.lag_sweep * jc)
    a = physics.RIPPLE_DECAY
    sd_w = physics.RIPPLE_SD * math.sqrt((1.0 - a) / (1.0 + a))
    sd_p = sd_w * physics.MOTOR_TAU / physics.KI
    jp_ripple_sq = (4.0 / 9.0) * 3.0 * (sd_p * UNIT_TICK_M) ** 2
    tau_c = 1.0 / (1.0 - a)
    turns = result.segment_turns_rad
    chord_sq = sum(4.0 * math.sin(t / 2.0) ** 2 for t in turns)
    angle = sum(abs(t) for t in turns)
    ripple_var = jp_ripple_sq * (chord_sq + 2.0 * tau_c * OMEGA * angle)
    boundary = abs(jc) * s + 3.0 * math.sqrt(jp_ripple_sq)
    return gain_part + 3.0 * math.sqrt(ripple_var) + boundary


@pytest.mark.parametrize(
    ("seed", "start"),
    [(1, None), (2, None), (3, None), (4, (1.5, 1.3, 0.0))],
    ids=["lab-1", "lab-2", "lab-3", "pen-centre-4"],
)
def test_thesis_behaviour_drift_stays_within_the_controller_bound(seed, start):
    result = thesis_drift("lab", seed=seed, decisions=DECISIONS, start=start)
    assert result.wall_contact_ticks == 0  # the drift is the controllers', not a wall's
    bound = drift_bound(result)
    # The bound is a few centimetres at this size, not one that cannot fail: with a latency
    # drawn per wheel instead of per packet the body ends 6 to 22 cm from its start here.
    assert bound < 0.08, bound
    assert result.displacement_m < bound, (result.displacement_m, bound)


def test_without_gain_mismatch_and_ripple_the_body_does_not_move(monkeypatch):
    """Slip and latency act on the three wheels alike; with equal gains and no ripple nothing
    is left to translate the body, so a spinning robot does not drift at all."""
    monkeypatch.setattr(physics, "RIPPLE_SD", 0.0)
    sim = Simulator("lab", seed=5)
    for m in sim.body.motors:
        m.gain = 1.0
    x_0, y_0 = sim.body.x, sim.body.y
    for t in range(5_000):
        c = (0, 10, -10)[(t // 37) % 3]
        sim.step((c, c, c))
    assert math.hypot(sim.body.x - x_0, sim.body.y - y_0) < 1e-9
