"""The yardsticks beside the learned policies (§5.2.8): the simulator's oracle for each reward
sensor, and the thesis's random behaviour run by the firmware itself.

The oracle (critter_sim.oracle) knows the true state and the simulator: the best of spinning
either way or coming to rest at the heading found by sweeping headings, using only the thesis's
three actions. It runs in the simulator's own process space (no firmware), on the learning run's
calibrated ranges, the same scenario, seeds and start headings as the firmware's trials.

The random behaviour is the firmware's Learning-mode behaviour (uniform over the three actions,
50% repeat bias, §5.2.2) on a trial pair: one run of `steps` decisions per start heading serves
every reward sensor, since the behaviour does not depend on them. Its rewards come from the
pair's step log (the normalized reading after each decision), pulled right after the run. The
firmware has no "behave but do not learn" mode, so the pair's learners do update during these
runs; that cannot change the behaviour's actions, and each checkpoint's weights are pushed again
before its trials.
"""

from __future__ import annotations

import numpy as np

from critter.errors import CritterError
from critter.experiment import Experiment
from critter.robot import Robot
from critter.steplog import Flag, Records, parse_chunks
from critter.trial import SETTLE_TICKS, wait_ticks
from critter_protocol.messages import Fault, Mode


def oracle_run(
    scenario: str, sensor: int, seed: int, steps: int, ranges: list, headings: list[float]
) -> dict:
    """One trial of the oracle for `sensor`: one evaluation per start heading."""
    from critter_sim.oracle import oracle_evaluation

    r = oracle_evaluation(
        scenario,
        sensor,
        seed=seed,
        steps=steps,
        ranges=[tuple(x) for x in ranges],
        start_headings_deg=list(headings),
    )
    return {
        "sensor": sensor,
        "mode": r.mode,
        "target_heading_deg": r.target_heading_deg,
        "target_headings_deg": list(r.target_headings_deg),
        "per_start": list(r.per_start),
        "start_headings_deg": list(r.start_headings_deg),
    }


def read_log_since(robot: Robot, offset: int) -> tuple[Records, int]:
    """The step log's records from byte `offset` (a chunk boundary) to its end, and the end."""
    info = robot.list_logs().logs[0]
    if info.start > offset:
        raise CritterError(
            f"the step log's ring overwrote byte {offset} before it was read: run fewer "
            "decisions between pulls"
        )
    data = bytearray()
    at = offset
    while at < info.end:
        chunk = robot.read_log(0, at, min(128, info.end - at))
        data += bytes(chunk.data)
        at += len(chunk.data)
        robot.keepalive()
    return parse_chunks(bytes(data), epoch=info.epoch), info.end


def normalized_rewards(
    records: Records, rows: np.ndarray, experiment: Experiment, sensor: int
) -> np.ndarray:
    """The firmware's reward (README, Firmware): the raw reading scaled by the calibrated range
    and clipped to [0, 1], in the firmware's Q16, as the learned policies' rewards are."""
    return experiment.rewards(records.sensors[rows, sensor], sensor)


def motors_clear(robot: Robot, timeout: float = 120.0) -> None:
    """Until no motor fault is flagged (a controller's status late after the calibration's
    spins, say): the robot refuses to learn while a fault is active."""
    robot.wait_for(
        lambda s: not s.faults & Fault.MOTOR,
        timeout,
        "the motors' fault flags to clear (the wheels coming to rest)",
    )


def random_run(
    robot: Robot,
    control,
    experiment: Experiment,
    heading: float,
    steps: int,
    timeout: float,
) -> dict:
    """The firmware's behaviour policy for `steps` decisions from `heading`; the records and the
    normalized reward of each thesis sensor after each decision, from the step log."""
    wait_ticks(robot, SETTLE_TICKS)
    control(op="set_pose", heading_deg=heading)
    wait_ticks(robot, 10)
    motors_clear(robot)
    offset = robot.list_logs().logs[0].end
    start = robot.learner_status(0).steps
    robot.set_mode(Mode.Learn())
    # The first decision starts an episode (no update), each later one is an update: `steps`
    # updates mean steps + 1 logged states, s_0 .. s_steps.
    robot.wait_for(
        lambda s: robot.learner_status(0).steps >= start + steps,
        timeout,
        "the random behaviour's decisions",
        poll_s=0.02,
    )
    robot.stop_to_idle()
    records, _end = read_log_since(robot, offset)
    kinds = records.flags & (Flag.LEARNED | Flag.EPISODE_START | Flag.FAULTED)
    rows = np.flatnonzero(kinds)
    if len(rows) < steps + 1:
        raise CritterError(
            f"the step log holds {len(rows)} records of a {steps}-decision random run"
        )
    rows = rows[: steps + 1]
    if records.flags[rows[0]] & Flag.EPISODE_START == 0 or np.any(
        records.flags[rows] & Flag.FAULTED
    ):
        raise CritterError("the random run was interrupted by a fault: run the demo again")
    if np.any(np.diff(records.tick[rows].astype(np.int64)) != 10):
        raise CritterError("the random run's decisions are not 10 ticks apart: a gap in the log")
    sensors = sorted({spec.reward_sensor for spec in experiment.learners})
    rewards = {s: normalized_rewards(records, rows[1:], experiment, s).tolist() for s in sensors}
    return {
        "heading_deg": heading,
        "steps": steps,
        "records": {
            "tick": records.tick[rows].astype(int).tolist(),
            "action": records.action[rows].astype(int).tolist(),
            "flags": records.flags[rows].astype(int).tolist(),
            "sensors": {str(s): records.sensors[rows, s].astype(int).tolist() for s in sensors},
        },
        "avg_reward": {str(s): float(np.mean(r)) for s, r in rewards.items()},
    }
