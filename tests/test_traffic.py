"""The planner's traffic rules on hand-made opponent sectors (no TORCS)."""

import numpy as np
import pytest

from racer.protocol import OPPONENT_RANGE
from racer.teacher.traffic import Traffic, TrafficRules
from tests.test_presets import settings

SECTOR_AHEAD_RIGHT, SECTOR_AHEAD_LEFT = 18, 17  # bearings +5 and -5 degrees


def sectors(**cars) -> np.ndarray:
    out = np.full(36, OPPONENT_RANGE)
    for name, distance in cars.items():
        out[int(name[1:])] = distance
    return out


def test_no_car_in_range_leaves_the_plan_alone():
    assert Traffic().update(sectors(), 50.0, 0.0, 6.0) == (None, None)
    # a car behind, or far to the side, is not in the corridor
    assert Traffic().update(sectors(s0=10.0, s9=8.0), 50.0, 0.0, 6.0) == (None, None)


def test_a_slower_car_ahead_caps_the_speed_and_is_passed_on_the_roomier_side():
    traffic = Traffic()
    caps, lines = [], []
    distances = np.arange(40.0, 11.9, -0.4)  # closing at 20 m/s, 12 m behind it at the end
    for distance in distances:
        line, cap = traffic.update(sectors(s18=distance), 50.0, -2.0, 6.0)
        caps.append(cap)
        lines.append(line)
    assert traffic._closing == pytest.approx(20.0 * np.cos(np.radians(5.0)), rel=1e-6)
    assert caps[0] is None  # at 40 m, 3.5 m to the side: not in the way yet
    capped = [c for c in caps if c is not None]
    assert capped == sorted(capped, reverse=True) and capped[0] < 50.0  # it brakes as it closes in
    assert capped[-1] < 50.0 - traffic._closing  # inside its gap: slower than the other car
    start = next(i for i, line in enumerate(lines) if line is not None)  # the pass begins where it blocks
    assert start == next(i for i, cap in enumerate(caps) if cap is not None)
    other = -2.0 - distances[start] * np.sin(np.radians(5.0))  # its offset: sector 18's middle, 5 degrees right
    assert lines[start] == pytest.approx(other + traffic.rules.clearance)  # more room on its left
    assert all(line == lines[start] for line in lines[start:])  # held while that car is ahead
    assert traffic.pass_side == 1 and Traffic().pass_side == 0
    line, cap = Traffic().update(sectors(s18=20.0), 50.0, -2.0, 6.0, passing=False)
    assert line is None and cap is not None  # in a corner it follows


def test_pass_inside_takes_the_next_bends_side_whatever_line_the_car_ahead_holds():
    """Squarely behind a car 10 m ahead (0.87 m to the right of our path), the roomier side follows its offset
    (left of it when it is right of the axis, right when left); with pass_inside the side is the next bend's,
    where that side has room."""
    ahead = 10.0 * np.sin(np.radians(5.0))  # m, sector 18's middle at 10 m: to the right of us
    sides = {}
    for d in (0.0, 2.0):  # our offset: the car ahead is just right (-0.87 m) or just left (1.13 m) of the axis
        for inside in (False, True):
            line, _ = Traffic(TrafficRules(pass_inside=inside)).update(sectors(s18=10.0), 50.0, d, 6.0, bend=-1)
            sides[d, inside] = int(np.sign(line - (d - ahead)))
    assert sides[0.0, False] == 1 and sides[2.0, False] == -1  # the roomier side flips with its offset
    assert sides[0.0, True] == sides[2.0, True] == -1  # the next bend is a right-hander: pass on its right
    line, _ = Traffic(TrafficRules(pass_inside=True)).update(sectors(s18=10.0), 50.0, -2.5, 6.0, bend=-1)
    assert line > -2.5 - ahead  # no room on its right (3 m beside it is 1.4 m from the edge): on its left
    far = 20.0 * np.sin(np.radians(5.0))  # 1.74 m: at 20 m the sector straight ahead puts it beside our path
    for inside, side in ((False, 1), (True, -1)):
        line, _ = Traffic(TrafficRules(pass_inside=inside)).update(sectors(s18=20.0), 50.0, 0.0, 7.0, bend=-1)
        assert np.sign(line + far) == side  # its estimate's side, or (it may be square ahead) the bend's
    line, _ = Traffic(TrafficRules(pass_inside=True)).update(sectors(s19=12.0), 50.0, 0.0, 7.0, bend=-1)
    assert line > -12.0 * np.sin(np.radians(15.0))  # a sector aside (2 m off at the least): it keeps its side


def test_a_car_alongside_keeps_its_distance_on_our_side():
    traffic = Traffic()
    # a car 2 m to our right and level with us (sector 27: bearing +95 degrees)
    line, cap = traffic.update(sectors(s27=2.0), 40.0, 1.0, 6.0)
    other = 1.0 - 2.0 * np.sin(np.radians(95.0))  # sector 27: 90-100 degrees
    assert line == pytest.approx(other + traffic.rules.alongside) and cap is None
    # squeezed against the left edge: as far from it as the track allows, never off the track
    reach = 6.0 - traffic.rules.edge
    assert traffic.update(sectors(s27=2.0), 40.0, 4.0, 6.0)[0] == pytest.approx(reach)
    # a plan that already keeps the distance is left alone
    assert Traffic().update(sectors(s27=2.0), 40.0, 1.0, 6.0, plan=4.0) == (None, None)


def test_a_pass_does_not_steer_into_another_car():
    # the car ahead (sector 18, 20 m, 1.7 m right) is passed on its left; with a second car 24 m ahead and
    # 2.1 m left (sector 17) along that way, the pass goes right of the first car instead
    rules = Traffic().rules
    other = -20.0 * np.sin(np.radians(5.0))
    alone = Traffic().update(sectors(s18=20.0), 50.0, 0.0, 7.0)[0]
    line, cap = Traffic().update(sectors(s18=20.0, s17=24.0), 50.0, 0.0, 7.0)
    assert alone == pytest.approx(other + rules.clearance)
    assert line == pytest.approx(other - rules.clearance) and cap is not None


def test_a_car_close_ahead_and_just_off_the_path_is_followed():
    rules = Traffic().rules
    # 10 m ahead at bearing 15 degrees right: y = 2.6 m, outside `width` but inside `width + near_margin`
    line, cap = Traffic().update(sectors(s19=10.0), 50.0, 0.0, 6.0, passing=False)
    assert rules.width < 10.0 * np.sin(np.radians(15.0)) < rules.width + rules.near_margin
    assert cap is not None and cap < 50.0
    # the same offset 30 m ahead is not in the way yet
    assert Traffic().update(sectors(s19=30.0 / np.cos(np.radians(15.0))), 50.0, 0.0, 6.0, passing=False)[1] is None


def test_a_car_in_the_path_is_followed_behind_a_nearer_one_beside_it():
    # 8.75 m at bearing -25 degrees: 7.9 m ahead and 3.7 m left, in the corridor but not in the way; 10 m at +5
    # degrees: squarely in the path behind it
    beside = sectors(s15=3.7 / np.sin(np.radians(25.0)))
    assert Traffic().update(beside, 40.0, 0.0, 6.0, passing=False) == (None, None)
    line, cap = Traffic().update(sectors(s15=3.7 / np.sin(np.radians(25.0)), s18=10.0), 40.0, 0.0, 6.0, passing=False)
    assert line is None and cap is not None and cap < 40.0


def test_the_cautious_rules_turn_the_three_passing_rules_off():
    rules = settings("traffic=cautious").traffic  # as racer.train composes it (+exp=dagger_traffic takes it)
    assert rules != TrafficRules() and rules.alongside_pull
    # a pass goes left of the first car, past the second one
    other = -20.0 * np.sin(np.radians(5.0))
    line, _ = Traffic(rules).update(sectors(s18=20.0, s17=24.0), 50.0, 0.0, 7.0)
    assert line == pytest.approx(other + rules.clearance)
    # a car close ahead and just off the path is not followed
    assert Traffic(rules).update(sectors(s19=10.0), 50.0, 0.0, 6.0, passing=False)[1] is None
    # a car alongside draws the line to `alongside` m beside it, even a plan already farther away
    line, _ = Traffic(rules).update(sectors(s27=2.0), 40.0, 1.0, 6.0, plan=4.0)
    assert line == pytest.approx(1.0 - 2.0 * np.sin(np.radians(95.0)) + rules.alongside)


def test_a_negative_rule_is_refused_by_name():
    with pytest.raises(ValueError, match=r"traffic\.gap=-1"):
        TrafficRules(gap=-1.0)


def test_a_commanded_side_is_the_only_one_passed_on():
    # squarely behind a car 20 m ahead, 1.7 m right of us (more room on its left); side=-1 passes right of it
    other = -20.0 * np.sin(np.radians(5.0))
    rules = Traffic().rules
    assert Traffic().update(sectors(s18=20.0), 50.0, 0.0, 7.0)[0] == pytest.approx(other + rules.clearance)
    traffic = Traffic()
    line, cap = traffic.update(sectors(s18=20.0), 50.0, 0.0, 7.0, side=-1)
    assert line == pytest.approx(other - rules.clearance) and cap is not None and traffic.pass_side == -1
    # no room on the right (4.6 m beside our right edge's reach): it follows instead of taking the left
    line, cap = Traffic().update(sectors(s18=20.0), 50.0, -4.0, 7.0, side=-1)
    assert line is None and cap is not None  # the cap of a car in the way (none on a free road)
    # a pass under way on the left is given up when the command asks for the right and there is no room there
    traffic = Traffic()
    traffic.update(sectors(s18=20.0), 50.0, -4.0, 7.0)
    assert traffic.pass_side == 1
    line, _ = traffic.update(sectors(s18=19.6), 50.0, -4.0, 7.0, side=-1)
    assert line is None and traffic.pass_side == 0


def test_a_commanded_pass_rides_out_a_bend_that_shows_for_a_few_ticks():
    from racer.teacher.traffic import COMMANDED_BEND_TICKS

    traffic = Traffic()
    traffic.update(sectors(s18=20.0), 50.0, 0.0, 7.0, side=-1)
    distance = 20.0
    for _ in range(COMMANDED_BEND_TICKS):  # the plan bends ahead: the pass runs on
        distance -= 0.2
        assert traffic.update(sectors(s18=distance), 50.0, 0.0, 7.0, passing=False, side=-1)[0] is not None
    distance -= 0.2
    assert traffic.update(sectors(s18=distance), 50.0, 0.0, 7.0, passing=False, side=-1)[0] is None
    distance -= 0.2  # the road straightens: a new pass starts, and rides out the next bend as long
    assert traffic.update(sectors(s18=distance), 50.0, 0.0, 7.0, side=-1)[0] is not None
    for _ in range(COMMANDED_BEND_TICKS):
        distance -= 0.2
        assert traffic.update(sectors(s18=distance), 50.0, 0.0, 7.0, passing=False, side=-1)[0] is not None
    plain = Traffic()  # without a commanded side the first tick of a bend gives it up
    plain.update(sectors(s18=20.0), 50.0, 0.0, 7.0)
    assert plain.update(sectors(s18=19.8), 50.0, 0.0, 7.0, passing=False)[0] is None


def test_hold_passes_nobody_and_follows_a_car_beside_the_path():
    # 15 m at bearing 15 degrees right: 3.9 m aside, in the corridor but not in the way
    assert Traffic().update(sectors(s19=15.0), 50.0, 0.0, 6.0) == (None, None)
    line, cap = Traffic().update(sectors(s19=15.0), 50.0, 0.0, 6.0, hold=True)
    assert line is None and cap is not None and cap < 50.0
    line, cap = Traffic().update(sectors(s18=20.0), 50.0, 0.0, 7.0, hold=True)  # squarely ahead: no pass
    assert line is None and cap is not None
