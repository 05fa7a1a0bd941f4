"""Reward (Eq. 3-4) and termination predicates on hand-made ticks (no TORCS)."""

import math

import numpy as np
import pytest

from racer.envs.reward import TERMS, RewardWeights, lap_bonus, reward, reward_terms, weight_vector
from racer.envs.termination import EndReason, TerminationConfig, TerminationTracker


def tick(dist=0.0, pos=0.0, angle=0.0, vx=0.0, damage=0.0, track=None):
    return {
        "distRaced": np.array([dist]),
        "trackPos": np.array([pos]),
        "angle": np.array([angle]),
        "speedX": np.array([vx]),
        "damage": np.array([damage]),
        "track": np.full(19, 200.0) if track is None else np.asarray(track, dtype=float),
    }


def test_straight_at_speed_hand_computed():
    # dd = 1.5, rho = 0.2, psi = 0.1, steer 0.3 -> 0.1, vx = 150 on a straight (all beams 200)
    t = reward_terms(tick(11.5, 0.2, 0.1, 150.0), tick(10.0), steer=0.1, prev_steer=0.3)
    assert t["progress"] == pytest.approx(1.5)
    assert t["lateral"] == pytest.approx(-0.05 * 0.04)
    assert t["heading"] == pytest.approx(-0.005)
    assert t["steer_rate"] == pytest.approx(-0.02)
    assert t["straight"] == pytest.approx(0.2 * 0.5)
    assert t["corner"] == 0.0  # tau = 0: no beam closer than 150 m
    expected = 1.5 - 0.1 - 0.002 - 0.005 - 0.02 + 0.1
    assert reward(tick(11.5, 0.2, 0.1, 150.0), tick(10.0), 0.1, 0.3) == pytest.approx(expected)


def test_corner_gate_damage_events_and_lap():
    track = np.full(19, 200.0)
    track[7:12] = [90, 60, 75, 80, 100]  # min 60 -> tau = 0.6
    cur = tick(5.0, 0.5, math.pi / 3, 90.0, damage=300.0, track=track)
    t = reward_terms(cur, tick(0.0), 0.0, 0.0, lap_time=85.0)
    assert t["corner"] == pytest.approx(90 / 300 * 0.5 * 0.5 * 0.6)
    assert t["straight"] == 0.0
    assert t["damage"] == pytest.approx(-0.025 * 200)  # clipped at 200 points
    assert t["lap"] == pytest.approx(505.0) == lap_bonus(85.0)
    assert lap_bonus(120.0) == 500.0
    off = reward_terms(tick(pos=1.2, angle=3.0), tick(), 0.0, 0.0)
    assert off["off_track"] == -1.0 and off["backwards"] == -10.0


def test_progress_is_clamped_against_respawn_artefacts():
    assert reward_terms(tick(100.0), tick(0.0), 0, 0)["progress"] == 50.0
    assert reward_terms(tick(0.0), tick(10.0), 0, 0)["progress"] == 0.0


def test_sentinel_beam_never_terminates():
    tr = TerminationTracker()
    for i in range(400):
        # a single -1 beam inside a hairpin: the tracker does not even look at beams
        assert tr.update(track_pos=0.3, angle=0.0, damage=0.0, dist_raced=float(i)) == EndReason.NONE


def test_off_track_needs_more_than_30_ticks():
    tr = TerminationTracker()
    for _ in range(30):
        assert tr.update(1.2, 0.0, 0.0, 0.0) == EndReason.NONE
    assert tr.update(1.2, 0.0, 0.0, 0.0) == EndReason.OFF_TRACK
    assert not EndReason.OFF_TRACK.truncates


def test_other_predicates():
    assert TerminationTracker().update(0.0, 2.0, 0.0, 0.0) == EndReason.REVERSED
    assert TerminationTracker().update(0.0, 0.0, 5001.0, 0.0) == EndReason.DAMAGE
    tr = TerminationTracker()
    reasons = [tr.update(0.0, 0.0, 0.0, i * 0.005) for i in range(251)]
    assert reasons[-1] == EndReason.STUCK and set(reasons[:-1]) == {EndReason.NONE}
    tr = TerminationTracker(TerminationConfig(max_ticks=5))
    reasons = [tr.update(0.0, 0.0, 0.0, i * 10.0) for i in range(5)]
    assert reasons[-1] == EndReason.TIME_LIMIT and EndReason.TIME_LIMIT.truncates


def test_reward_weights_in_term_order_and_bad_ones_named():
    assert weight_vector(RewardWeights()) is None  # the seed's weights: the terms are summed as they are
    w = weight_vector({"damage": 4.0, "contact": 2})
    assert len(w) == len(TERMS) and w[TERMS.index("damage")] == 4.0 and w[TERMS.index("contact")] == 2.0
    assert sum(w) == len(TERMS) - 2 + 6.0
    with pytest.raises(ValueError, match=r"\['damge'\] name no reward term"):
        weight_vector({"damge": 4.0})
    with pytest.raises(ValueError, match="env.reward_weights.overtake=nan"):
        weight_vector(RewardWeights(overtake=float("nan")))
