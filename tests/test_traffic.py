"""The planner's traffic rules on hand-made opponent sectors (no TORCS)."""

import numpy as np
import pytest

from racer.teacher.traffic import RANGE, Traffic

SECTOR_AHEAD_RIGHT, SECTOR_AHEAD_LEFT = 18, 17  # bearings +5 and -5 degrees


def sectors(**cars) -> np.ndarray:
    out = np.full(36, RANGE)
    for name, distance in cars.items():
        out[int(name[1:])] = distance
    return out


def test_no_car_in_range_leaves_the_plan_alone():
    assert Traffic().update(sectors(), 50.0, 0.0, 6.0) == (None, None)
    # a car behind, or far to the side, is not in the corridor
    assert Traffic().update(sectors(s0=10.0, s9=8.0), 50.0, 0.0, 6.0) == (None, None)


def test_a_slower_car_ahead_caps_the_speed_and_is_passed_on_the_roomier_side():
    traffic = Traffic()
    caps = []
    for distance in (40.0, 39.6, 39.2, 38.8, 38.4):  # closing at 20 m/s
        line, cap = traffic.update(sectors(s18=distance), 50.0, -2.0, 6.0)
        caps.append(cap)
    assert traffic._closing == pytest.approx(20.0 * np.cos(np.radians(5.0)) * (1 - 0.7**4), rel=1e-6)
    assert caps[-1] < 50.0 and caps[-1] < caps[0]  # it brakes harder as it closes in
    other = -2.0 - 38.4 * np.sin(np.radians(5.0))  # the other car's offset from the axis, right of us
    assert line == pytest.approx(other + traffic.rules.clearance)  # more room on its left
    line, cap = Traffic().update(sectors(s18=30.0), 50.0, -2.0, 6.0, passing=False)
    assert line is None and cap is not None  # in a corner it follows


def test_a_car_alongside_keeps_its_distance_on_our_side():
    traffic = Traffic()
    # a car 2 m to our right and level with us (sector 27: bearing +95 degrees)
    line, cap = traffic.update(sectors(s27=2.0), 40.0, 1.0, 6.0)
    other = 1.0 - 2.0 * np.sin(np.radians(95.0))
    assert line == pytest.approx(other + traffic.rules.clearance) and cap is None
    # no room on our side (we are at the left edge): no line that leaves the track
    assert traffic.update(sectors(s27=2.0), 40.0, 4.0, 6.0)[0] is None
