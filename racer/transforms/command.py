"""High-level driving commands for conditional imitation (seeds 001 and 002), the racing driver's kind.

TORCS has no intersections, so a command says where on the track to drive, or in traffic how to deal with the
car ahead. :data:`COMMAND_SETS` holds two sets of three:

- ``road`` (:data:`COMMANDS`): ``follow_line`` (the racing line, anywhere on the track), ``keep_left`` and
  ``keep_right`` (inside the lateral band of :data:`BANDS`, in ``trackPos``: +1 the left edge, -1 the right);
- ``traffic`` (:data:`TRAFFIC_COMMANDS`): ``pass_left`` and ``pass_right`` (a car ahead is passed on that side,
  or followed where that side has no room) and ``hold`` (no pass: the car ahead is followed).

A :class:`CommandSchedule` splits an episode into segments of distance raced (each drawn uniformly in
``segment`` m) and gives each segment a command other than the one before it, drawn uniformly.

:class:`CommandTransform` writes the command of the car's segment every tick as the one-hot key
``"high_level_command"`` (``batch + (3,)``, float32, the set's order, a ``OneHot`` spec) and appends it
to ``"observation"`` (an :class:`racer.transforms.ObservationLayout` with ``commands`` reads it there). Each
episode's schedule is seeded by one draw of torch's global generator at its reset, so a seeded run, or a race
seeded as :func:`racer.evaluation.races.race_seed` seeds it, repeats its commands.

It also scores them (:meth:`CommandTransform.scores`), past the first ``settle`` m of each segment (the car's
move to the new band, or the end of a pass begun under the last command), 0 for a segment in which the car left
the track (``|trackPos| > 1``):

- a band: the share of ticks inside the commanded band;
- ``pass_left`` / ``pass_right``: the share of the segment's passes (a gain in ``racePos``) made on that side,
  the side read off the nearest other car at that tick (right of us: passed on its left); a segment without a
  pass is not scored;
- ``hold``: 1 without a pass, 0 with one, over segments with a car within :data:`TRAFFIC_AHEAD` m ahead at some
  scored tick (without one there was nothing to hold behind).

:func:`command_success` averages them per command.
"""

from __future__ import annotations

import bisect
import random
from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, OneHot, Unbounded
from torchrl.envs.transforms import Transform

from racer.keys import OBSERVATION, SCR
from racer.protocol import OPPONENT_BEARINGS, OPPONENT_RANGE

__all__ = ["BANDS", "COMMANDS", "COMMAND_SETS", "HIGH_LEVEL_COMMAND", "MIRRORED", "PASS_SIDES", "TRAFFIC_AHEAD",
           "TRAFFIC_COMMANDS", "CommandSchedule", "CommandTransform", "SegmentScore", "check_command_set",
           "command_success", "describe_success", "find_command_transform", "in_band", "pass_side_of"]  # fmt: skip

HIGH_LEVEL_COMMAND = "high_level_command"
COMMANDS = ("follow_line", "keep_left", "keep_right")
TRAFFIC_COMMANDS = ("pass_left", "pass_right", "hold")
#: Each set's commands, in the one-hot's order.
COMMAND_SETS = {"road": COMMANDS, "traffic": TRAFFIC_COMMANDS}
#: Each road command's lateral band, (low, high) of ``trackPos``; follow_line's is the whole track.
BANDS = {"follow_line": (-1.0, 1.0), "keep_left": (0.25, 0.75), "keep_right": (-0.75, -0.25)}
#: The side each pass command passes on: +1 left, -1 right.
PASS_SIDES = {"pass_left": 1, "pass_right": -1}
#: Each command's mirror image (left and right swapped); a command not named is its own.
MIRRORED = {"keep_left": "keep_right", "keep_right": "keep_left", "pass_left": "pass_right", "pass_right": "pass_left"}
TRAFFIC_AHEAD = 50.0  # m: a car this near ahead (within 30 degrees of straight ahead) is traffic to hold behind
_BEARING = np.array(OPPONENT_BEARINGS)
_AHEAD = np.abs(_BEARING) < np.radians(30.0)


def check_command_set(name: str) -> tuple[str, ...]:
    """The commands of the set ``name`` (:data:`COMMAND_SETS`); a bad name raises naming the sets."""
    try:
        return COMMAND_SETS[name]
    except (KeyError, TypeError):
        raise ValueError(f"command set {name!r}: choose one of {sorted(COMMAND_SETS)}") from None


def in_band(command: str, track_pos: float) -> bool:
    """Whether ``trackPos`` lies inside ``command``'s band (:data:`BANDS`)."""
    low, high = BANDS[command]
    return low <= track_pos <= high


def pass_side_of(opponents: np.ndarray) -> int:
    """The side a car passed on when its nearest other car reads ``opponents`` (the 36 sectors, m): +1 left (that
    car is to the right), -1 right, 0 with no car in range."""
    i = int(np.argmin(opponents))
    if opponents[i] >= OPPONENT_RANGE:
        return 0
    return 1 if _BEARING[i] > 0 else -1


def check_segment(segment) -> tuple[float, float]:
    """``segment`` as (low, high) m, 0 < low <= high; a bad one raises naming it."""
    try:
        low, high = (float(x) for x in segment)
    except (TypeError, ValueError):
        raise ValueError(f"command segment {segment!r}: give [low, high], the metres a command lasts") from None
    if not 0 < low <= high:
        raise ValueError(f"command segment [{low}, {high}]: give 0 < low <= high metres")
    return low, high


class CommandSchedule:
    """One episode's commands by distance raced: segments of lengths uniform in ``segment`` m, the first
    command uniform over ``names``, each later one uniform over the others; drawn as far as asked, from
    ``random.Random(seed)``."""

    def __init__(self, names: tuple[str, ...] = COMMANDS, segment=(200.0, 500.0), seed: int = 0) -> None:
        if len(names) < 2:
            raise ValueError(f"a command schedule of {list(names)}: give at least two commands to switch between")
        self.names, self.segment = tuple(names), check_segment(segment)
        self.rng = random.Random(seed)
        self.ends: list[float] = []  # m of distance raced where each segment ends
        self.indices: list[int] = []  # each segment's command (index into names)

    def _extend(self) -> None:
        start = self.ends[-1] if self.ends else 0.0
        self.ends.append(start + self.rng.uniform(*self.segment))
        others = [i for i in range(len(self.names)) if not self.indices or i != self.indices[-1]]
        self.indices.append(self.rng.choice(others))

    def segment_at(self, distance: float) -> int:
        """The number of the segment (0 first) that ``distance`` m raced falls in (negative distances: 0)."""
        distance = max(float(distance), 0.0)
        while not self.ends or distance >= self.ends[-1]:
            self._extend()
        return bisect.bisect_right(self.ends, distance)

    def index_at(self, distance: float) -> int:
        """The command's index at ``distance`` m raced."""
        return self.indices[self.segment_at(distance)]

    def start_of(self, segment: int) -> float:
        """m raced where ``segment`` begins."""
        return self.ends[segment - 1] if segment > 0 else 0.0


@dataclass
class SegmentScore:
    """One commanded segment of an episode: its command, the racer car (index in the batch), the ticks scored
    (past the settle distance), those inside the band (road commands), those with a car within
    :data:`TRAFFIC_AHEAD` m ahead and the side of each pass made (traffic commands: +1 left, -1 right, 0 unknown),
    and whether the car left the track in it."""

    command: str
    ticks: int = 0
    in_band: int = 0
    left_track: bool = False
    car: int = 0
    traffic_ticks: int = 0
    passes: list[int] = field(default_factory=list)

    @property
    def success(self) -> float | None:
        """The segment's score as the module docstring defines it per command, 0 if the car left the track; None
        where nothing was scored."""
        if self.left_track:
            return 0.0
        if self.command in PASS_SIDES:
            side = PASS_SIDES[self.command]
            return sum(p == side for p in self.passes) / len(self.passes) if self.passes else None
        if self.command == "hold":
            return float(not self.passes) if self.traffic_ticks else None
        return self.in_band / self.ticks if self.ticks else None


@dataclass
class _Car:
    schedule: CommandSchedule
    segment: int = -1
    position: float | None = None  # racePos a tick before
    scores: list[SegmentScore] = field(default_factory=list)


class CommandTransform(Transform):
    """Writes the car's high-level command (one-hot ``"high_level_command"``, ``batch + (3,)``) and appends it
    to ``"observation"``, every reset and step; scores each segment as the module docstring says.

    Reads ``("scr", "distRaced")`` (m) and ``("scr", "trackPos")``, and for the traffic set ``("scr",
    "racePos")`` and ``("scr", "opponents")`` (m); place it after every transform that builds ``"observation"``
    (ObservationVector, OpponentMotion, TrackPreview), so the command is its last values.

    Args:
        segment: (low, high) m a command lasts.
        settle: m at the start of each segment left out of its score.
        command_set: the commands drawn, a key of :data:`COMMAND_SETS`.
    """

    def __init__(self, segment=(200.0, 500.0), settle: float = 100.0, command_set: str = "road") -> None:
        super().__init__(in_keys=[SCR, OBSERVATION], out_keys=[OBSERVATION, HIGH_LEVEL_COMMAND])
        self.segment = check_segment(segment)
        if settle < 0:
            raise ValueError(f"command settle={settle}: give the metres of each segment left unscored, >= 0")
        self.settle = float(settle)
        self.command_set, self.names = command_set, check_command_set(command_set)
        self.cars: list[_Car] = []
        self.finished: list[SegmentScore] = []  # the scores of ended episodes

    def _new_episode(self, i: int) -> None:
        car = _Car(CommandSchedule(self.names, self.segment, int(torch.randint(0, 2**31 - 1, ()).item())))
        if i < len(self.cars):
            self.finished += self.cars[i].scores
            self.cars[i] = car
        else:
            self.cars.append(car)

    def _write(self, out: TensorDictBase) -> TensorDictBase:
        scr = out.get(SCR)
        raced = scr.get("distRaced").reshape(-1)
        pos = scr.get("trackPos").reshape(-1)
        traffic = self.command_set == "traffic"
        if traffic:
            position = scr.get("racePos").reshape(-1)
            opponents = scr.get("opponents").reshape(len(raced), -1).numpy()
        onehot = torch.zeros(len(raced), len(self.names), dtype=torch.float32)
        for i, car in enumerate(self.cars):
            segment = car.schedule.segment_at(float(raced[i]))
            index = car.schedule.indices[segment]
            onehot[i, index] = 1.0
            if segment != car.segment:
                car.scores.append(SegmentScore(self.names[index], car=i))
                car.segment = segment
            score = car.scores[-1]
            scored = float(raced[i]) - car.schedule.start_of(segment) >= self.settle
            if scored:
                score.ticks += 1
                score.in_band += score.command in BANDS and in_band(score.command, float(pos[i]))
            if traffic:
                now = float(position[i])
                if scored:
                    score.traffic_ticks += bool((opponents[i][_AHEAD] < TRAFFIC_AHEAD).any())
                    if car.position is not None and now < car.position:  # a pass (or more) this tick
                        score.passes += [pass_side_of(opponents[i])] * int(car.position - now)
                car.position = now
            score.left_track |= abs(float(pos[i])) > 1.0
        onehot = onehot.reshape(*out.batch_size, len(self.names))
        out.set(HIGH_LEVEL_COMMAND, onehot)
        return out.set(OBSERVATION, torch.cat([out.get(OBSERVATION), onehot], dim=-1))

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        n = max(1, tensordict_reset.batch_size.numel())
        mask = tensordict.get("_reset", None) if tensordict is not None else None
        flags = mask.reshape(-1).tolist() if mask is not None and mask.numel() == n else [True] * n
        for i in range(n):
            if flags[i] or i >= len(self.cars):
                self._new_episode(i)
        return self._write(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._write(next_tensordict)

    def scores(self, car: int | None = None) -> list[SegmentScore]:
        """Every segment so far, of ended episodes and of the ones under way (of racer car ``car`` alone, if
        given)."""
        every = self.finished + [s for c in self.cars for s in c.scores]
        return every if car is None else [s for s in every if s.car == car]

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        batch, n = observation_spec.shape, len(self.names)
        spec = observation_spec[OBSERVATION]
        observation_spec[OBSERVATION] = Unbounded(shape=spec.shape[:-1] + (spec.shape[-1] + n,), dtype=torch.float32)
        observation_spec[HIGH_LEVEL_COMMAND] = OneHot(n=n, shape=batch + (n,), dtype=torch.float32)
        return observation_spec


def find_command_transform(env) -> CommandTransform | None:
    """The :class:`CommandTransform` of a TransformedEnv's stack (None without one)."""
    transforms = getattr(env, "transform", None)
    for t in transforms if transforms is not None else ():
        if isinstance(t, CommandTransform):
            return t
    return None


def command_success(scores: list[SegmentScore], names: tuple[str, ...] = COMMANDS) -> dict[str, dict]:
    """Per command of ``names`` (a set of :data:`COMMAND_SETS`): ``segments`` scored, ``success`` (their mean
    score, None with none) and ``left_track`` (segments in which the car left it); traffic commands add
    ``passes`` (made over all their segments, scored or not)."""
    out = {}
    for name in names:
        mine = [s for s in scores if s.command == name and s.success is not None]
        out[name] = {"segments": len(mine),
                     "success": sum(s.success for s in mine) / len(mine) if mine else None,
                     "left_track": sum(s.left_track for s in mine)}  # fmt: skip
        if name in TRAFFIC_COMMANDS:
            out[name]["passes"] = sum(len(s.passes) for s in scores if s.command == name)
    return out


def describe_success(success: dict[str, dict]) -> str:
    """One line of :func:`command_success`'s result: each command's success over its segments (and passes)."""
    parts = []
    for name, c in success.items():
        text = f"{name} {c['success']:.3f} over {c['segments']} segment(s)" if c["success"] is not None else (
            f"{name} not scored")  # fmt: skip
        parts.append(text + (f", {c['passes']} pass(es)" if "passes" in c else ""))
    return "; ".join(parts)
