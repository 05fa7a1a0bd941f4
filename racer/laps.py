"""One lap attempt: drive from a standing start until the laps are done, the episode ends or a tick limit.

Every path that drives "until a lap, an end or a tick limit" uses :func:`drive`:
evaluation with telemetry (``racer.evaluate``), the distillation trainer's
closed-loop laps, the off-policy trainer's evaluation laps and the tuning
trial. The ticks come from one of two sources, each yielding one
:class:`Step` per tick:

- :func:`env_steps`: a (transformed, unbatched) TorchRL env and a policy;
  ``Step.data`` is the step's TensorDict (``td["next"]`` is the output).
- :func:`lane_steps`: a :class:`racer.envs.torcs_lane.TorcsLane` and a function
  from the raw sensor vector to the SCR command, without TorchRL's per-step
  machinery (the tuning trial's fast path); ``Step.data`` is the lane's
  :class:`~racer.envs.torcs_lane.Tick`. :func:`lane_commands` makes that
  function from a NumPy policy (raw fields to action) and the driving aids.

A per-tick hook (``on_tick``) sees every :class:`Step`; telemetry is one.
The result is a :class:`LapResult` either way.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from racer.envs.step import advance
from racer.envs.termination import EndReason
from racer import protocol
from racer.envs.torcs.race_file import RaceConfig
from racer.envs.torcs_env import commands_from
from racer.envs.torcs_lane import TorcsLane
from racer.transforms.aids import AIDS_FIELDS, AidsConfig, aids_command
from racer.keys import END_REASON, LAP_TIME, NEXT, SCR, STALE_TICKS

_F = protocol.SENSOR_SLICES
_DIST, _SPEED, _DAMAGE = (_F[name].start for name in ("distRaced", "speedX", "damage"))


@dataclass(frozen=True)
class Step:
    """One tick of an attempt, as the driver reads it.

    Attributes:
        distance: m, distRaced after the tick.
        speed: km/h, speedX after the tick.
        damage: damage points after the tick.
        lap_time: s of the lap completed at this tick, 0 otherwise.
        reason: why the episode ends here (``EndReason.NONE`` while it runs).
        stale: ticks the server simulated on a stale command during the tick.
        data: the source's own record of the tick (a TensorDict or a lane ``Tick``).
    """

    distance: float
    speed: float
    damage: float
    lap_time: float
    reason: EndReason
    stale: int
    data: Any


@dataclass
class LapResult:
    """What an attempt at ``wanted`` laps from a standing start gave.

    Attributes:
        wanted: laps the attempt was to drive.
        laps: s, each completed lap in order (the first is the standing-start lap).
        end_reason: the predicate that ended the episode; ``NONE`` when the
            laps were done or the tick limit came first.
        ticks: ticks driven.
        distance: m, distRaced at the last tick.
        stale_ticks: ticks simulated on a stale command, in all.
        damage: damage points at the last tick.
        top_speed: km/h, the highest speedX.
        track_length: m, the track's length when the driver's caller knows it (None otherwise).
    """

    wanted: int
    laps: list[float] = field(default_factory=list)
    end_reason: EndReason = EndReason.NONE
    ticks: int = 0
    distance: float = 0.0
    stale_ticks: int = 0
    damage: float = 0.0
    top_speed: float = 0.0
    track_length: float | None = None

    @property
    def complete(self) -> bool:
        return len(self.laps) >= self.wanted

    @property
    def first_lap(self) -> float | None:
        """s of the standing-start lap, None when none was completed."""
        return self.laps[0] if self.laps else None

    @property
    def outcome(self) -> str:
        """``"complete"``, ``"tick limit"`` or ``"failed: REASON"``."""
        if self.complete:
            return "complete"
        return "tick limit" if self.end_reason == EndReason.NONE else f"failed: {self.end_reason.name}"


def mean_lap(results: Iterable[LapResult]) -> float | None:
    """s, the mean of ``results``' standing-start laps to the millisecond; None unless every one lapped."""
    laps = [r.first_lap for r in results]
    return round(sum(laps) / len(laps), 3) if laps and None not in laps else None


def attempt_race(race: RaceConfig) -> RaceConfig:
    """The race an attempt at ``race.laps`` laps runs in: one lap more (so the last counted lap ends on a
    sensor message, not at the race's end) and one race in the file (each attempt starts TORCS's race anew)."""
    return replace(race, laps=race.laps + 1, races=1)


def drive(
    steps: Iterator[Step], laps: int = 1, max_ticks: int | None = None, on_tick: Callable[[Step], None] | None = None
) -> LapResult:
    """Consume ``steps`` until ``laps`` laps are completed, the episode ends, or ``max_ticks`` ticks
    (None: the source's own time limit decides); ``on_tick`` sees every step first."""
    if laps < 1:
        raise ValueError(f"laps={laps}: an attempt drives at least one lap")
    result = LapResult(wanted=laps)
    try:
        for step in steps:
            result.ticks += 1
            result.distance, result.damage = step.distance, step.damage
            result.top_speed = max(result.top_speed, step.speed)
            result.stale_ticks += step.stale
            if on_tick is not None:
                on_tick(step)
            if step.lap_time > 0:
                result.laps.append(step.lap_time)
                if result.complete:
                    break
            if step.reason != EndReason.NONE:
                result.end_reason = step.reason
                break
            if max_ticks is not None and result.ticks >= max_ticks:
                break
    finally:
        steps.close()
    return result


def lane_commands(
    act: Callable[[dict[str, np.ndarray]], np.ndarray], aids: AidsConfig, fields: Iterable[str]
) -> Callable[[np.ndarray], protocol.Command]:
    """The SCR command for a raw sensor vector: ``act`` (the named ``fields`` as float32 NumPy arrays, as under
    ``("scr", NAME)`` on every other path, to the 2-dim action) through ``aids`` (NumPy throughout)."""
    names = sorted(set(fields) | set(AIDS_FIELDS))

    def command(flat: np.ndarray) -> protocol.Command:
        values = flat.astype(np.float32)
        scr = {name: values[_F[name]] for name in names}
        return commands_from(aids_command(act(scr), scr, aids), 1)[0]

    return command


def env_steps(env: EnvBase, policy: Callable[[TensorDictBase], TensorDictBase]) -> Iterator[Step]:
    """Reset ``env`` (unbatched) and step it with ``policy`` for as long as the consumer reads."""
    td = env.reset()
    while True:
        td = env.step(policy(td))
        nxt = td.get(NEXT)
        scr = nxt.get(SCR)
        yield Step(
            distance=scr.get("distRaced").item(), speed=scr.get("speedX").item(), damage=scr.get("damage").item(),
            lap_time=decimal_seconds(nxt.get(LAP_TIME)), reason=EndReason(nxt.get(END_REASON).item()),
            stale=nxt.get(STALE_TICKS).item(), data=td,
        )  # fmt: skip
        td = advance(td)


def decimal_seconds(value) -> float:
    """A float32 tensor's value as the shortest decimal that rounds to it (84.768, not 84.76799774),
    so both sources report a lap time alike."""
    return float(str(np.float32(value.item())))


def lane_steps(lane: TorcsLane, act: Callable[[np.ndarray], protocol.Command]) -> Iterator[Step]:
    """Start an episode on ``lane`` and send ``act(raw sensor vector)`` every tick."""
    flat = lane.start_episode()
    while True:
        lane.send(act(flat))
        tick = lane.receive()
        flat = tick.obs
        yield Step(
            distance=float(flat[_DIST]), speed=float(flat[_SPEED]), damage=float(flat[_DAMAGE]),
            lap_time=tick.lap_time, reason=tick.reason, stale=tick.stale, data=tick,
        )  # fmt: skip
