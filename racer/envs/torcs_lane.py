"""One TORCS instance and its current episode: the unbatched core of ``TorcsEnv``.

A lane owns a :class:`TorcsInstance` and its :class:`ScrClient`, and turns
each tick's raw sensor vector into the reward and the end-of-episode decision.
It knows nothing of TorchRL: :class:`racer.envs.TorcsEnv` batches lanes and
builds TensorDicts. A step is split into :meth:`TorcsLane.send` and
:meth:`TorcsLane.receive` so that a batched env can send to every lane before
it waits for any, letting the TORCS processes simulate side by side.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from racer.envs.reward import TERMS, reward_terms
from racer.envs.termination import EndReason, TerminationConfig, TerminationTracker
from racer.envs.torcs import protocol
from racer.envs.torcs.client import RaceOver, ScrClient, ServerLost
from racer.envs.torcs.instance import SYNC, TorcsCrashed, TorcsInstance
from racer.envs.torcs.race_file import RaceConfig

_F = protocol.SENSOR_SLICES
_NO_TERMS = (0.0,) * len(TERMS)
_NO_COMMAND = (0.0, 0.0, 0.0, 0.0, 0.0)
_REWARD_FIELDS = {name: _F[name] for name in ("angle", "damage", "distRaced", "speedX", "track", "trackPos")}


def _reward_view(flat: np.ndarray) -> dict[str, list[float]]:
    """The fields the reward reads, as lists of Python floats (cheaper than numpy scalars here)."""
    values = flat.tolist()
    return {name: values[s] for name, s in _REWARD_FIELDS.items()}


@dataclass
class TorcsEnvConfig:
    """Everything a :class:`racer.envs.TorcsEnv` needs.

    Attributes:
        race: the race (track, car, laps, fuel/damage factors, opponents).
        port: UDP port of the SCR driver; a batched env uses ``port``,
            ``port + 1``, ... for its instances.
        timeout_us: server reply timeout, µs of wall time; 0 = synchronous
            (training default), 10000 = league conditions.
        bind: address the server binds.
        termination: thresholds of the episode-ending predicates.
        on_crash: ``"raise"`` stops with :class:`TorcsCrashed`; ``"restart"``
            ends the episode (SERVER_LOST) and starts TORCS again at reset.
        server_timeout: s without a message before the server counts as lost.
        angles: the 19 range-finder angles, degrees, negative to the left.
    """

    race: RaceConfig = field(default_factory=RaceConfig)
    port: int = 3001
    timeout_us: int = SYNC
    bind: str = "127.0.0.1"
    termination: TerminationConfig = field(default_factory=TerminationConfig)
    on_crash: str = "raise"
    server_timeout: float = 2.0
    angles: tuple[float, ...] = protocol.DEFAULT_ANGLES


@dataclass
class Tick:
    """What one lane reports for one step.

    Attributes:
        obs: raw sensor vector, float64, shape ``(protocol.SENSOR_SIZE,)``.
        reason: why the episode ends here (``EndReason.NONE`` while it runs).
        reward: Eq. 3-4 reward of the step (0 when the race or server ended it).
        terms: the reward's terms in :data:`racer.envs.reward.TERMS` order (their sum is ``reward``).
        lap_time: s of the lap completed at this step, 0 otherwise.
        stale: ticks the server simulated on a stale command during the step.
        sent: the command this step sent, after clamping: (accel, brake, steer,
            clutch, gear); zeros at the start of an episode.
    """

    obs: np.ndarray
    reason: EndReason = EndReason.NONE
    reward: float = 0.0
    terms: tuple[float, ...] = _NO_TERMS
    lap_time: float = 0.0
    stale: int = 0
    sent: tuple[float, ...] = _NO_COMMAND


class TorcsLane:
    """One TORCS instance on ``port`` with the state of its current episode.

    ``track_length`` (m) is the loaded track's centre-line length, known once
    TORCS has started (after the first :meth:`start_episode`). The lane holds
    the one copy of the previous tick's steering command (the reward's
    steer-rate term reads it). ``rewards=False`` skips the reward (each tick's
    ``reward`` and ``terms`` are 0) for drivers that score laps only.
    """

    def __init__(self, config: TorcsEnvConfig, port: int, rewards: bool = True) -> None:
        self.config = config
        self.port = port
        self.rewards = rewards
        self.instance = TorcsInstance(race=config.race, port=port, timeout_us=config.timeout_us, bind=config.bind)
        self.client: ScrClient | None = None
        self.tracker = TerminationTracker(config.termination)
        self.obs = np.zeros(protocol.SENSOR_SIZE)
        self.track_length: float | None = None
        self._in_race = False
        self._sent = _NO_COMMAND
        self._prev_steer = 0.0
        self._stale_before = 0
        self._race_over = False

    # -- episodes ------------------------------------------------------------

    def start_episode(self) -> np.ndarray:
        """A fresh standing start; returns its first sensor vector (owned by the lane)."""
        flat = self._new_race()
        self._in_race = True
        self.tracker.reset()
        self.obs = flat.copy()
        self._sent = _NO_COMMAND
        self._prev_steer = 0.0
        return self.obs

    def _connect(self) -> np.ndarray:
        """Start (or restart) TORCS and identify; returns the first sensor vector."""
        if self.client is None:
            host = "127.0.0.1" if self.config.bind in ("0.0.0.0", "") else self.config.bind
            self.client = ScrClient(self.port, host, angles=self.config.angles, server_timeout=self.config.server_timeout)
            self.instance.client = self.client.local_address  # the robot obeys this socket alone
        if self.instance.running:
            self.instance.restart_process()
        else:
            self.instance.start()
        try:
            flat = self.client.identify(deadline=10.0)
        except ServerLost as e:
            self.instance.check_health()  # a precise error when TORCS died (busy port, bad race)
            raise TorcsCrashed(f"{e}; TORCS log {self.instance.log_path}:\n{self.instance.log_tail()}") from None
        self.track_length = self.instance.track_length()
        return flat

    def _new_race(self) -> np.ndarray:
        if self.client is None or not self.instance.running:
            return self._connect()
        try:
            if self._in_race:
                return self.client.restart()
            return self.client.identify(deadline=2.0)  # the next race of the file waits for us
        except ServerLost:
            return self._connect()  # the race file ran out of races, or TORCS died between episodes

    # -- steps ---------------------------------------------------------------

    def send(self, cmd: protocol.Command) -> None:
        """First half of a step: send this tick's command."""
        self._stale_before = self.client.stale_ticks
        self._sent = (cmd.accel, cmd.brake, cmd.steer, cmd.clutch, float(cmd.gear))
        try:
            self.client.send_command(cmd)
            self._race_over = False
        except RaceOver:
            self._race_over = True

    def receive(self) -> Tick:
        """Second half of a step: the next sensor message, its reward and the end decision."""
        prev = self.obs
        try:
            if self._race_over:
                raise RaceOver("***shutdown*** arrived before the command went out")
            flat = self.client.receive()
        except RaceOver:
            self._in_race = False
            return Tick(prev, EndReason.RACE_OVER, sent=self._sent)
        except ServerLost as e:
            self._in_race = False
            if self.config.on_crash == "raise":
                raise TorcsCrashed(
                    f"{e}. TORCS log {self.instance.log_path}:\n{self.instance.log_tail()}\n"
                    "Pass on_crash='restart' to end the episode and restart TORCS instead."
                ) from None
            return Tick(prev, EndReason.SERVER_LOST, sent=self._sent)
        cur = flat.copy()
        lap_time = None
        if cur[_F["curLapTime"]][0] < prev[_F["curLapTime"]][0] and cur[_F["lastLapTime"]][0] > 0:
            lap_time = float(cur[_F["lastLapTime"]][0])
        steer = self._sent[2]
        terms = (
            tuple(reward_terms(_reward_view(cur), _reward_view(prev), steer, self._prev_steer, lap_time).values())
            if self.rewards
            else _NO_TERMS
        )
        reason = self.tracker.update(
            cur[_F["trackPos"]][0], cur[_F["angle"]][0], cur[_F["damage"]][0], cur[_F["distRaced"]][0]
        )
        self.obs = cur
        self._prev_steer = steer
        stale = self.client.stale_ticks - self._stale_before
        return Tick(cur, reason, sum(terms), terms, lap_time or 0.0, stale, self._sent)

    def close(self) -> None:
        """Stop TORCS (by its own process group) and release the socket."""
        if self.client is not None:
            self.client.close()
            self.client = None
        self.instance.close()
