"""Replaying a pulled step log through critter_learn's bank: the robot's learning, offline.

The bank is rebuilt from the log's experiment record (critter.experiment.build_bank); each record
either starts an episode (`Bank.start`) or completes the transition from the previous record
(`Bank.step` with the previous action and its behaviour probability), exactly as the firmware's
decision loop did, so the fixed-point replay gives the robot's weights bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from critter.errors import CritterError
from critter.experiment import N_ACTIONS, TILE_SENSORS, Experiment, build_bank
from critter.steplog import (
    MU_ONE_Q15,
    Flag,
    Records,
)
from critter.weights import Weights
from critter_protocol.sensors import SENSOR_NAMES


@dataclass(frozen=True)
class Decision:
    """One record of the log as the decision loop meets it: `start` begins an episode at record
    `i` with `last_action`; otherwise it completes the transition from the previous record with
    action `a_t` taken with behaviour probability `b_t`."""

    i: int
    start: bool
    a_t: int
    b_t: float


def transition_records(records: Records) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every learned transition of the log as record indices, in order: (start, end, follows),
    the records of x_t and x_{t+1}, and whether transition t starts where t − 1 ended (the
    trace carries over; False at an episode's first transition and after a gap)."""
    start, end = [], []
    prev = -1
    for d in decisions(records):
        if not d.start:
            start.append(prev)
            end.append(d.i)
        prev = d.i
    start_a, end_a = np.asarray(start, np.int64), np.asarray(end, np.int64)
    follows = np.zeros(len(end_a), dtype=bool)
    follows[1:] = start_a[1:] == end_a[:-1]
    return start_a, end_a, follows


def decisions(records: Records) -> Iterator[Decision]:
    """The log's episode starts and learned transitions in order, as the firmware's decision
    loop made them; evaluating and faulted records are left out (they end an episode's
    transitions). CritterError if a transition's start is missing (a gap in the log)."""
    prev = -1  # index of the previous record of the running episode
    flags = records.flags
    last_action = records.last_action
    for i in range(len(records)):
        kind = int(flags[i]) & 0x0F
        if kind & (Flag.EVALUATING | Flag.FAULTED):
            prev = -1
            continue
        if int(records.action[i]) >= N_ACTIONS or int(last_action[i]) >= N_ACTIONS:
            raise CritterError(
                f"log record {records.decision[i]} holds action {int(records.action[i])} (last "
                f"action {int(last_action[i])}), not one of the {N_ACTIONS} actions: the log is "
                "damaged; pull it again"
            )
        if kind & Flag.EPISODE_START:
            yield Decision(i, True, int(last_action[i]), 1.0)
        elif kind & Flag.LEARNED:
            if prev < 0 or int(last_action[i]) != int(records.action[prev]):
                raise CritterError(
                    f"log record {records.decision[i]} completes a transition whose start is "
                    "not in the log: the log has a gap; pull it again"
                )
            mu = int(records.mu_q15[prev])
            if not 0 < mu <= MU_ONE_Q15:
                raise CritterError(
                    f"log record {records.decision[prev]} holds behaviour probability "
                    f"{mu}/{MU_ONE_Q15}, not in (0, 1]: the log is damaged; pull it again"
                )
            yield Decision(i, False, int(records.action[prev]), mu / MU_ONE_Q15)
        prev = i


def replay(
    records: Records,
    experiment: Experiment,
    *,
    scalar: str = "fixed",
    checkpoints: tuple[int, ...] = (),
    on_checkpoint: Callable[[int, Weights], None] | None = None,
    progress: Callable[[int, int], None] | None = None,
):
    """Replay every learned transition; returns (bank, updates). CritterError, before any
    learning, if the log lacks a sensor the bank reads (a tile-coder input or a reward) or a
    checkpoint is past the log's learned decisions."""
    needed = {s: "a tile-coder input" for s in TILE_SENSORS}
    for k, spec in enumerate(experiment.learners):
        needed.setdefault(spec.reward_sensor, f"learner {k}'s reward")
    missing = [f"{SENSOR_NAMES[s]} ({why})" for s, why in needed.items() if s not in records.logged]
    if missing:
        raise CritterError(
            f"the log does not hold {', '.join(missing)}: a replay would read zeros there; "
            "pull a log that logged every sensor (critter logs pull)"
        )
    steps = list(decisions(records))
    learned = sum(1 for d in steps if not d.start)
    past = [c for c in checkpoints if c > learned]
    if past:
        raise CritterError(
            f"checkpoint {min(past)} is past the log's {learned} learned decisions: give "
            f"checkpoints up to {learned}"
        )
    bank = build_bank(experiment, scalar=scalar)
    pending = sorted(set(checkpoints))
    updates = 0
    sensors = records.sensors.astype(np.int32)
    n = len(records)
    for d in steps:
        if d.start:
            bank.start(sensors[d.i], d.a_t)
        else:
            bank.step(sensors[d.i], d.a_t, b_t=d.b_t)
            updates += 1
            while pending and updates == pending[0]:
                pending.pop(0)
                if on_checkpoint is not None:
                    on_checkpoint(updates, weights_of(bank, experiment, scalar, updates))
        if progress is not None and d.i % 1000 == 0:
            progress(d.i, n)
    return bank, updates


def weights_of(bank, experiment: Experiment, scalar: str, updates: int) -> Weights:
    """The bank's weights in the weights file format (f64 weights rounded to the Q-formats)."""
    from critter.weights import q_formats

    q = q_formats()
    k_n = bank.n_learners
    if scalar == "fixed":
        theta = np.stack([bank.theta_raw(k) for k in range(k_n)]).astype(np.int32)
        w_frac = q["w"][1]
        w = np.stack([np.round(bank.w(k) * 2.0**w_frac) for k in range(k_n)]).astype(np.int32)
    else:
        # f64 weights in the file's Q-formats, saturated as the fixed-point words would be.
        def words(values: np.ndarray, frac: int) -> np.ndarray:
            return np.clip(np.round(values * 2.0**frac), -(2**31), 2**31 - 1).astype(np.int32)

        theta = np.stack([words(bank.theta(k), q["theta"][1]) for k in range(k_n)])
        w = np.stack([words(bank.w(k), q["w"][1]) for k in range(k_n)])
    return Weights(
        experiment, theta, w, source={"kind": "replay", "scalar": scalar, "decisions": updates}
    )
