"""The native firmware with the simulator in lockstep, driven over the host link (issue 6):
calibrate, learn 5,000 decisions, evaluate a learner, pull the log, read the weights, and
replay the log through critter_learn's fixed-point bank to the same weights, bit for bit.
"""

from __future__ import annotations

import time
import zlib

import numpy as np
import pytest

from critter_protocol.errors import NackError
from critter_protocol.messages import (
    Ack,
    Argument,
    Command,
    Fault,
    Mode,
    ModeKind,
    NackDetail,
    Parameter,
    ParameterId,
    WeightsChunk,
    WeightVector,
)

pytestmark = [pytest.mark.hil, pytest.mark.slow]

SENSOR_COUNT = 46
MAG_X, IR_DISTANCE_2, WHEEL_SPEED_0 = 13, 18, 0
DECISIONS = 5_000


def cl_formats():
    import critter_learn as cl

    return cl.FORMATS


def replay_bank(robot, records, step_log):
    """Rebuild the robot's bank from its parameters and ranges, and replay the log."""
    import critter_learn as cl

    ranges = {}
    for s in range(SENSOR_COUNT):
        p = robot.parameter(ParameterId.CalibrationRange(sensor=s))
        ranges[s] = (p.min, max(p.max, p.min + 1))
    tc = cl.TileCoder(
        inputs=[(s, *ranges[s]) for s in (MAG_X, IR_DISTANCE_2, WHEEL_SPEED_0)],
        bins=8,
        tilings=4,
        n_actions=3,
    )
    active = tc.active_per_state
    learners = []
    for k in range(8):
        c = robot.parameter(ParameterId.Learner(learner=k)).config
        learners.append(
            dict(
                reward=(c.reward_sensor, *ranges[c.reward_sensor]),
                kind="greedy_gq",
                gamma=float(np.float32(c.gamma)),
                lam=float(np.float32(c.lambda_)),
                alpha_theta=float(np.float32(c.alpha_theta)) / active,
                alpha_w=float(np.float32(c.alpha_w)) / active,
                seed=1 + k,  # BankConfig::THESIS seed + k (firmware/app/src/thesis_bank.rs)
            )
        )
    bank = cl.Bank(tc, learners=learners, scalar="fixed", trace_capacity=128)

    def full(rec):
        # Every record holds all 46 raw sensors.
        return np.array(rec.sensors, dtype=np.int32)

    prev = None
    updates = 0
    for rec in records:
        kind = rec.flags & 0x0F
        if kind & (step_log.EVALUATING | step_log.FAULTED):
            prev = None
            continue
        if kind & step_log.EPISODE_START:
            bank.start(full(rec), rec.last_action)
        elif kind & step_log.LEARNED:
            assert prev is not None, "a learned record follows a record of its episode"
            assert rec.last_action == prev.action
            bank.step(full(rec), prev.action, b_t=prev.mu_q15 / 32768.0)
            updates += 1
        prev = rec
    return bank, updates


def test_calibrate_learn_evaluate_pull_log_read_weights_and_replay(native_robot, step_log) -> None:
    robot, sim = native_robot
    t0 = time.monotonic()

    # --- calibration: each action for 5 s (1,500 ticks), then Idle with the ranges set.
    assert isinstance(robot.command(Command.SetMode(mode=Mode.Calibrate())), Ack)
    robot.wait_for(lambda s: s.mode == ModeKind.Calibrating, 5, "calibration to start")
    robot.wait_for(lambda s: s.mode == ModeKind.Idle, 60, "calibration to finish")
    t_cal = time.monotonic() - t0
    mag = robot.parameter(ParameterId.CalibrationRange(sensor=MAG_X))
    wheel = robot.parameter(ParameterId.CalibrationRange(sensor=WHEEL_SPEED_0))
    ir2 = robot.parameter(ParameterId.CalibrationRange(sensor=IR_DISTANCE_2))
    # A full turn each way sweeps the compass and drives wheel 0 both ways.
    assert mag.max - mag.min > 100, mag
    assert wheel.min < 0 < wheel.max, wheel
    assert ir2.max > ir2.min, ir2

    # --- learning: 5,000 decisions (50,000 ticks) under the behaviour policy.
    t1 = time.monotonic()
    robot.set_mode(Mode.Learn())
    robot.wait_for(lambda s: s.mode == ModeKind.Learning, 5, "learning to start")
    while robot.learner_status(0).steps < DECISIONS:
        robot.pump(0.2)
        assert robot.alive() and sim.poll() is None, "firmware and simulator keep running"
    robot.set_mode(Mode.Idle())
    t_learn = time.monotonic() - t1
    learned = [robot.learner_status(k) for k in range(8)]
    assert all(ls.steps == learned[0].steps >= DECISIONS for ls in learned)
    assert sum(ls.saturations for ls in learned) == 0
    assert all(0 < ls.recent_abs_delta_q16 < 65536 * 50 for ls in learned), learned
    learning_drops = [d for d in robot.drops if d.mode == ModeKind.Learning]
    assert learning_drops, "StateDrops arrive at the telemetry rate while learning"
    assert {d.action for d in learning_drops} <= {0, 1, 2}

    # --- evaluation: learner 1 (magnetometer X) greedy for 50 decisions, learning off.
    robot.set_mode(Mode.Evaluate(learner=1, steps=50))
    robot.wait_for(lambda s: s.mode == ModeKind.Evaluating, 5, "evaluation to start")
    done = robot.wait_for(lambda s: s.mode == ModeKind.Idle, 60, "evaluation to finish")
    assert done.evaluation_steps_left == 0
    assert done.evaluation_steps_done == 50
    eval_reward = done.evaluation_reward_sum_q16 / 65536
    assert robot.learner_status(1).steps == learned[1].steps, "no learning while evaluating"

    # --- the log: every chunk's CRC, continuous sequence numbers, nothing overwritten.
    t2 = time.monotonic()
    logs, data = robot.pull_log()
    info = logs.logs[0]
    assert info.overwritten == 0 and info.start == 0
    headers, records = step_log.parse(data)
    assert [h.seq for h in headers] == list(range(len(headers)))
    first = 0
    for h in headers:
        assert h.first_decision == first, "no gap between chunks"
        first += h.records
    t_pull = time.monotonic() - t2
    learn_records = [r for r in records if r.flags & (step_log.LEARNED | step_log.EPISODE_START)]
    eval_records = [r for r in records if r.flags & step_log.EVALUATING]
    assert len(eval_records) == 50
    # The robot's evaluation reward is the sum of normalized MagX after each of the 50 actions:
    # the states of records 1..49 and the final state (not logged), each in [0, 1].
    lo, hi = mag.min, max(mag.max, mag.min + 1)
    logged_sum = sum(
        min(max((r.sensors[MAG_X] - lo) / (hi - lo), 0.0), 1.0) for r in eval_records[1:]
    )
    assert logged_sum - 0.01 <= eval_reward <= logged_sum + 1.0 + 0.01, (eval_reward, logged_sum)
    assert len(learn_records) >= DECISIONS
    # Decisions are every 10th tick.
    ticks = [r.tick for r in learn_records]
    gaps = np.diff(ticks)
    assert set(gaps[gaps < 100].tolist()) == {10}
    # The behaviour policy's repeat bias is visible in the log: P(repeat) = 0.5 + 0.5/3.
    learned_steps = [r for r in records if r.flags & step_log.LEARNED]
    repeats = np.mean([r.action == r.last_action for r in learned_steps])
    assert abs(repeats - 2 / 3) < 0.03, repeats

    # --- the weights of every learner, and the replay through critter_learn.
    t3 = time.monotonic()
    theta = {k: robot.read_weights(k, WeightVector.Theta) for k in range(8)}
    w = {k: robot.read_weights(k, WeightVector.W) for k in range(8)}
    t_weights = time.monotonic() - t3
    assert any(any(v != 0 for v in theta[k]) for k in range(8)), "the robot learned something"
    for k in range(8):
        raw = np.array(theta[k] + w[k], dtype="<i4").tobytes()
        assert zlib.crc32(raw) & 0xFFFFFFFF == learned[k].weights_crc, f"learner {k} CRC"

    bank, updates = replay_bank(robot, records, step_log)
    assert updates == learned[0].steps
    for k in range(8):
        # Bit for bit: the raw fixed-point words of both weight vectors.
        np.testing.assert_array_equal(bank.theta_raw(k), np.array(theta[k], np.int32), f"θ {k}")
        # w as float64 is exact (int32 words over 2^frac), in critter_learn's w format.
        w_frac = cl_formats()["w"][1]
        np.testing.assert_array_equal(bank.w(k), np.array(w[k], np.float64) / 2**w_frac, f"w {k}")
    # Evaluating ran learner 1's greedy policy: at every evaluated state the robot's action is
    # the replayed learner's greedy action, ties split by the bits of (robot seed, learner,
    # tick) (RobotConfig::default().seed, firmware/app/src/robot.rs).
    import critter_learn as cl

    for rec in eval_records:
        sensors = np.array(rec.sensors, dtype=np.int32)
        bits = cl.tie_bits(0x00C0_FFEE, 1, rec.tick)
        assert bank.greedy_action_at(1, sensors, rec.last_action, tie_bits=bits) == rec.action, rec
    print(
        f"HIL native: calibrate {t_cal:.1f} s, learn {DECISIONS} decisions {t_learn:.1f} s, "
        f"log pull {len(data)} B {t_pull:.1f} s, weights {t_weights:.1f} s"
    )


def test_host_silence_stops_the_wheels_and_is_counted_despite_unsigned_heartbeats(
    native_robot,
) -> None:
    robot, _ = native_robot
    robot.set_mode(Mode.Learn())
    robot.pump(0.5)
    # 1.5 s of unsigned Heartbeats only: they do not count as the host (anyone can send them),
    # so the 1 s safety timeout stops the wheels and pauses learning.
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline:
        robot.client.heartbeat(int(time.monotonic() * 1000))
        time.sleep(0.1)
    robot.drops.clear()
    robot.pump(0.3)
    s = robot.status()
    assert s.link_timeout_stops >= 1
    assert s.mode in (ModeKind.Learning, ModeKind.Stopped)
    stopped = [d for d in robot.drops if d.faults & Fault.LINK_TIMEOUT]
    # The first drops after the silence still show the stop, with the wheels at 0.
    assert robot.drops and (stopped or robot.drops[0].wheel_commands == (0, 0, 0))
    assert all(d.wheel_commands == (0, 0, 0) for d in stopped)
    # Signed traffic resumed: the fault clears.
    robot.pump(0.3)
    assert not (robot.status().faults & Fault.LINK_TIMEOUT)


def test_parameters_round_trip_and_refuse_out_of_range(native_robot) -> None:
    robot, _ = native_robot
    robot.command(
        Command.SetParameter(parameter=Parameter.CalibrationRange(sensor=38, min=14592, max=15101))
    )
    p = robot.parameter(ParameterId.CalibrationRange(sensor=38))
    assert (p.min, p.max) == (14592, 15101)
    assert robot.parameter(ParameterId.TelemetryRate()).period_ticks == 2
    robot.command(Command.SetParameter(parameter=Parameter.TelemetryRate(period_ticks=5)))
    assert robot.parameter(ParameterId.TelemetryRate()).period_ticks == 5
    # StateDrops now come every 5 ticks. The lockstep world runs far faster than real time and
    # the board never blocks on a host that reads too slowly (it drops whole bytes of telemetry,
    # counted), so a drop may be missing; every one that arrives is on the 5-tick grid.
    robot.wait_for(lambda s: s.tick > 50, 20, "the simulator's ticks")
    robot.drops.clear()
    robot.pump(0.5)
    ticks = [d.tick for d in robot.drops]
    gaps = np.diff(ticks)
    assert len(ticks) > 5 and np.all(gaps % 5 == 0) and np.median(gaps) == 5, ticks
    # Weights written from the host read back (Idle only).
    values = list(range(-16, 16))
    robot.command(
        Command.WriteWeights(
            chunk=WeightsChunk(
                learner=2, vector=WeightVector.W, offset=100, total=6156, values=values
            )
        )
    )
    back = robot.command(Command.ReadWeights(learner=2, vector=WeightVector.W, offset=100, len=32))
    assert list(back.values) == values and back.total == 6156
    # A chunk whose total is not the vector's length (a writer that has the learner's size
    # wrong) is refused, and no weight changes.
    with pytest.raises(NackError) as refused:
        robot.command(
            Command.WriteWeights(
                chunk=WeightsChunk(
                    learner=2, vector=WeightVector.W, offset=100, total=5, values=[7] * 32
                )
            )
        )
    assert refused.value.detail == NackDetail.Argument(argument=Argument.WeightsRange)
    back = robot.command(Command.ReadWeights(learner=2, vector=WeightVector.W, offset=100, len=32))
    assert list(back.values) == values
    c = robot.parameter(ParameterId.Learner(learner=3)).config
    assert (c.reward_sensor, round(c.gamma, 6), round(c.lambda_, 6)) == (18, 0.98, 0.4)


def test_motor_silence_stops_the_wheels_pauses_learning_and_is_counted(controlled_robot) -> None:
    robot, control = controlled_robot
    robot.wait_for(lambda s: s.tick > 50, 20, "the simulator's ticks")
    robot.set_mode(Mode.Learn())
    robot.pump(0.3)
    assert robot.status().faults & Fault.MOTOR == 0
    deadline = time.monotonic() + 20
    while robot.learner_status(0).steps == 0:  # learning before the fault
        assert time.monotonic() < deadline, "no learning within 20 s"
        robot.pump(0.1)
    # Motor controller 1 stops sending status frames: after 5 ticks the wheels stop.
    control(op="silence_motor", motor=1, silent=True)
    robot.pump(0.5)
    robot.drops.clear()
    robot.pump(0.3)
    s = robot.status()
    # At least the missing controller; the others may flag current limiting while the robot
    # drags a coasting wheel, and every raised fault is counted.
    assert s.motor_fault_stops >= 1
    assert s.faults & Fault.MOTOR and s.mode == ModeKind.Stopped
    assert robot.drops and all(d.wheel_commands == (0, 0, 0) for d in robot.drops)
    paused = robot.learner_status(0).steps
    robot.pump(0.5)
    assert robot.learner_status(0).steps == paused, "learning paused"
    # It comes back: the fault clears and learning resumes.
    control(op="silence_motor", motor=1, silent=False)
    robot.wait_for(lambda s: not s.faults & Fault.MOTOR, 10, "the motor fault to clear")
    deadline = time.monotonic() + 20
    while robot.learner_status(0).steps == paused:  # learning resumes
        assert time.monotonic() < deadline, "learning did not resume within 20 s"
        robot.pump(0.1)
    assert robot.alive()
