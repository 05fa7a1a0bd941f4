"""Seed 004's rewards: the stage-1 time trial (Eq. 3 and the lap bonus of Eq. 4) and stage 2's race terms.

Pure functions of one tick's raw SCR fields and the tick before; no state.
Fields are read from mappings keyed by SCR names
(``racer.protocol.SENSOR_FIELDS``) whose values are sequences
(numpy arrays or lists) of that field's values.

    r_t = dd - 0.1 - 0.05 rho^2 - 0.05 |psi| - 0.1 |steer_t - steer_{t-1}|
          + 0.2 vx/300 K[straight] + vx/300 |cos psi| (1 - |rho|) tau
          - 0.025 min(d_damage, 200) + events

dd: increment of distRaced in m, clamped to [0, 50]; rho: trackPos; psi: angle
(rad); vx: speedX (km/h); K[straight]: the three central beams (8, 9, 10) all
beyond 150 m; tau = max(0, 1 - min(track[7:12]) / 150), the corner gate over
beams 7-11 (a -1 beam counts as 0 m); events: -1 per tick with |rho| > 1, -10
per tick with cos psi < 0, and 500 + max(0, 90 - T_lap) per completed lap.

Stage 2 (section 3.4's racing variant, :func:`race_terms`) adds

    proximity  -0.1 (1 - d / 10) for the nearest opponent inside 10 m (d: m, the ``opponents`` sectors)
    overtake   +5 per position gained at the tick, -5 per position lost (racePos)
    contact    -5 at the first tick of a contact: damage rose while an opponent was within 6 m

The seed names the three terms and the 10 m, the +5 and the -5; the proximity
weight (0.1 a tick at 0 m, the scale of Eq. 3's shaping terms) and the 6 m of a
contact (centre to centre: nose to tail of two car1-ow1 is about 4.5 m) are
racer's. A lost position costs what a gained one pays, so dropping back to
pass again earns nothing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import astuple, make_dataclass

#: Names of the terms :func:`reward_terms` returns, in order.
TIME_TRIAL_TERMS = (
    "progress", "time", "lateral", "heading", "steer_rate", "straight",
    "corner", "damage", "off_track", "backwards", "lap",
)  # fmt: skip
#: Names of the terms :func:`race_terms` returns, in order.
RACE_TERMS = ("proximity", "overtake", "contact")
#: Every term an env reports (``"reward_terms"``): the race terms are 0 under the time-trial reward.
TERMS = TIME_TRIAL_TERMS + RACE_TERMS
#: The rewards :class:`racer.envs.TorcsEnvConfig` offers.
REWARDS = ("time_trial", "race")

#: A multiplier per term of :data:`TERMS` (a field each, 1.0 by default): ``TorcsEnvConfig.reward_weights``, so
#: ``env.reward_weights.damage=4`` makes a damage point cost four times Eq. 3's 0.025. The step's reward is the
#: sum of the weighted terms, and ``"reward_terms"`` reports them weighted.
RewardWeights = make_dataclass("RewardWeights", [(name, float, 1.0) for name in TERMS])
RewardWeights.__module__ = __name__  # importable by name: pickle and multiprocessing find it here


def weight_vector(weights: RewardWeights | Mapping[str, float]) -> tuple[float, ...] | None:
    """The weights (a :class:`RewardWeights`, or a mapping of some terms' names to their multipliers) in
    :data:`TERMS` order, or None when every one is 1 (the terms are then summed as they are).

    Raises:
        ValueError: a name that is no term, or a weight that is not a finite number, named with its term.
    """
    if isinstance(weights, Mapping):
        unknown = sorted(set(weights) - set(TERMS))
        if unknown:
            raise ValueError(f"env.reward_weights: {unknown} name no reward term; the terms are {TERMS}")
        weights = RewardWeights(**weights)
    values = tuple(float(w) for w in astuple(weights))
    for name, w in zip(TERMS, values):
        if not math.isfinite(w):
            raise ValueError(f"env.reward_weights.{name}={w}: give a finite multiplier (1.0 keeps the term as it is)")
    return None if all(w == 1.0 for w in values) else values

DAMAGE_WEIGHT = 0.025  # per damage point (Eq. 3)
PROXIMITY_RANGE = 10.0  # m
PROXIMITY_WEIGHT = 0.1  # per tick, at 0 m
OVERTAKE_BONUS = 5.0  # per position
CONTACT_PENALTY = 5.0  # per contact
CONTACT_DISTANCE = 6.0  # m, centre to centre


def lap_bonus(lap_time: float) -> float:
    """Eq. 4: 500 + max(0, 90 - T_lap), T_lap in seconds."""
    return 500.0 + max(0.0, 90.0 - lap_time)


def reward_terms(
    cur: Mapping[str, Sequence[float]],
    prev: Mapping[str, Sequence[float]],
    steer: float,
    prev_steer: float,
    lap_time: float | None = None,
) -> dict[str, float]:
    """Each term of Eq. 3 for the tick ``prev`` -> ``cur``; their sum is the reward.

    Args:
        cur, prev: raw SCR fields of this tick and the one before.
        steer, prev_steer: the steering commands sent at the two ticks, [-1, 1].
        lap_time: seconds of the lap completed at this tick, or None.
    """
    rho = float(cur["trackPos"][0])
    psi = float(cur["angle"][0])
    vx = float(cur["speedX"][0])
    track = cur["track"]
    dd = min(max(float(cur["distRaced"][0] - prev["distRaced"][0]), 0.0), 50.0)
    d_damage = max(float(cur["damage"][0] - prev["damage"][0]), 0.0)
    straight = all(beam > 150.0 for beam in track[8:11])
    tau = max(0.0, 1.0 - max(float(min(track[7:12])), 0.0) / 150.0)
    cos_psi = math.cos(psi)
    return {
        "progress": dd,
        "time": -0.1,
        "lateral": -0.05 * rho * rho,
        "heading": -0.05 * abs(psi),
        "steer_rate": -0.1 * abs(steer - prev_steer),
        "straight": 0.2 * vx / 300.0 if straight else 0.0,
        "corner": vx / 300.0 * abs(cos_psi) * (1.0 - abs(rho)) * tau,
        "damage": -DAMAGE_WEIGHT * min(d_damage, 200.0),
        "off_track": -1.0 if abs(rho) > 1.0 else 0.0,
        "backwards": -10.0 if cos_psi < 0.0 else 0.0,
        "lap": lap_bonus(lap_time) if lap_time is not None else 0.0,
    }


def race_terms(
    cur: Mapping[str, Sequence[float]], prev: Mapping[str, Sequence[float]], contact: bool
) -> dict[str, float]:
    """Stage 2's terms for the tick ``prev`` -> ``cur`` (fields as for :func:`reward_terms`, with
    ``opponents`` and ``racePos``); ``contact``: a contact began at this tick."""
    near = float(min(cur["opponents"]))
    return {
        "proximity": -PROXIMITY_WEIGHT * max(0.0, 1.0 - near / PROXIMITY_RANGE),
        "overtake": OVERTAKE_BONUS * float(prev["racePos"][0] - cur["racePos"][0]),
        "contact": -CONTACT_PENALTY if contact else 0.0,
    }


def reward(
    cur: Mapping[str, Sequence[float]],
    prev: Mapping[str, Sequence[float]],
    steer: float,
    prev_steer: float,
    lap_time: float | None = None,
) -> float:
    """The scalar time-trial reward of Eq. 3 (the sum of :func:`reward_terms`)."""
    return sum(reward_terms(cur, prev, steer, prev_steer, lap_time).values())
