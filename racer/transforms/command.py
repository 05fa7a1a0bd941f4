"""High-level driving commands for conditional imitation (seeds 001 and 002), the racing driver's kind.

TORCS has no intersections, so a command says where on the track to drive: :data:`COMMANDS` are
``follow_line`` (the racing line, anywhere on the track), ``keep_left`` and ``keep_right`` (inside the lateral
band of :data:`BANDS`, in ``trackPos``: +1 the left edge, -1 the right). A :class:`CommandSchedule` splits an
episode into segments of distance raced (each drawn uniformly in ``segment`` m) and gives each segment a
command other than the one before it, drawn uniformly.

:class:`CommandTransform` writes the command of the car's segment every tick as the one-hot key
``"high_level_command"`` (``batch + (3,)``, float32, :data:`COMMANDS`' order, a ``OneHot`` spec) and appends it
to ``"observation"`` (an :class:`racer.transforms.ObservationLayout` with ``commands`` reads it there). Each
episode's schedule is seeded by one draw of torch's global generator at its reset, so a seeded run, or a race
seeded as :func:`racer.evaluation.races.race_seed` seeds it, repeats its commands.

It also scores them (:meth:`CommandTransform.scores`): over every segment, past its first ``settle`` m (the
car's move to the new band), the share of ticks inside the commanded band, 0 for a segment in which the car
left the track (``|trackPos| > 1``). :func:`command_success` averages them per command.
"""

from __future__ import annotations

import bisect
import random
from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, OneHot, Unbounded
from torchrl.envs.transforms import Transform

from racer.keys import OBSERVATION, SCR

__all__ = ["BANDS", "COMMANDS", "HIGH_LEVEL_COMMAND", "CommandSchedule", "CommandTransform", "SegmentScore",
           "command_success", "find_command_transform", "in_band"]  # fmt: skip

HIGH_LEVEL_COMMAND = "high_level_command"
COMMANDS = ("follow_line", "keep_left", "keep_right")
#: Each command's lateral band, (low, high) of ``trackPos``; follow_line's is the whole track.
BANDS = {"follow_line": (-1.0, 1.0), "keep_left": (0.25, 0.75), "keep_right": (-0.75, -0.25)}


def in_band(command: str, track_pos: float) -> bool:
    """Whether ``trackPos`` lies inside ``command``'s band (:data:`BANDS`)."""
    low, high = BANDS[command]
    return low <= track_pos <= high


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
    """One commanded segment of an episode: its command, the ticks scored (past the settle distance), those
    inside the band, and whether the car left the track in it."""

    command: str
    ticks: int = 0
    in_band: int = 0
    left_track: bool = False

    @property
    def success(self) -> float | None:
        """The share of its scored ticks inside the band, 0 if the car left the track; None with no tick scored."""
        if self.left_track:
            return 0.0
        return self.in_band / self.ticks if self.ticks else None


@dataclass
class _Car:
    schedule: CommandSchedule
    segment: int = -1
    scores: list[SegmentScore] = field(default_factory=list)


class CommandTransform(Transform):
    """Writes the car's high-level command (one-hot ``"high_level_command"``, ``batch + (3,)``) and appends it
    to ``"observation"``, every reset and step; scores each segment as the module docstring says.

    Reads ``("scr", "distRaced")`` (m) and ``("scr", "trackPos")``; place it after every transform that builds
    ``"observation"`` (ObservationVector, OpponentMotion, TrackPreview), so the command is its last values.

    Args:
        segment: (low, high) m a command lasts.
        settle: m at the start of each segment left out of its score.
    """

    def __init__(self, segment=(200.0, 500.0), settle: float = 100.0) -> None:
        super().__init__(in_keys=[SCR, OBSERVATION], out_keys=[OBSERVATION, HIGH_LEVEL_COMMAND])
        self.segment = check_segment(segment)
        if settle < 0:
            raise ValueError(f"command settle={settle}: give the metres of each segment left unscored, >= 0")
        self.settle = float(settle)
        self.cars: list[_Car] = []
        self.finished: list[SegmentScore] = []  # the scores of ended episodes

    def _new_episode(self, i: int) -> None:
        car = _Car(CommandSchedule(COMMANDS, self.segment, int(torch.randint(0, 2**31 - 1, ()).item())))
        if i < len(self.cars):
            self.finished += self.cars[i].scores
            self.cars[i] = car
        else:
            self.cars.append(car)

    def _write(self, out: TensorDictBase) -> TensorDictBase:
        raced = out.get((SCR, "distRaced")).reshape(-1)
        pos = out.get((SCR, "trackPos")).reshape(-1)
        onehot = torch.zeros(len(raced), len(COMMANDS), dtype=torch.float32)
        for i, car in enumerate(self.cars):
            segment = car.schedule.segment_at(float(raced[i]))
            index = car.schedule.indices[segment]
            onehot[i, index] = 1.0
            if segment != car.segment:
                car.scores.append(SegmentScore(COMMANDS[index]))
                car.segment = segment
            score = car.scores[-1]
            if float(raced[i]) - car.schedule.start_of(segment) >= self.settle:
                score.ticks += 1
                score.in_band += in_band(score.command, float(pos[i]))
            score.left_track |= abs(float(pos[i])) > 1.0
        onehot = onehot.reshape(*out.batch_size, len(COMMANDS))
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

    def scores(self) -> list[SegmentScore]:
        """Every segment so far, of ended episodes and of the ones under way."""
        return self.finished + [s for car in self.cars for s in car.scores]

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        batch = observation_spec.shape
        spec = observation_spec[OBSERVATION]
        observation_spec[OBSERVATION] = Unbounded(shape=spec.shape[:-1] + (spec.shape[-1] + len(COMMANDS),),
                                                  dtype=torch.float32)  # fmt: skip
        observation_spec[HIGH_LEVEL_COMMAND] = OneHot(n=len(COMMANDS), shape=batch + (len(COMMANDS),),
                                                      dtype=torch.float32)  # fmt: skip
        return observation_spec


def find_command_transform(env) -> CommandTransform | None:
    """The :class:`CommandTransform` of a TransformedEnv's stack (None without one)."""
    transforms = getattr(env, "transform", None)
    for t in transforms if transforms is not None else ():
        if isinstance(t, CommandTransform):
            return t
    return None


def command_success(scores: list[SegmentScore]) -> dict[str, dict]:
    """Per command of :data:`COMMANDS`: ``segments`` scored, ``success`` (their mean share inside the band,
    None with none) and ``left_track`` (segments in which the car left it)."""
    out = {}
    for name in COMMANDS:
        mine = [s for s in scores if s.command == name and s.success is not None]
        out[name] = {"segments": len(mine),
                     "success": sum(s.success for s in mine) / len(mine) if mine else None,
                     "left_track": sum(s.left_track for s in mine)}  # fmt: skip
    return out
