"""One TORCS instance and its current episode: the unbatched core of ``TorcsEnv``.

A lane owns a :class:`TorcsInstance` and its :class:`ScrClient`, and turns
each tick's raw sensor vector into the reward and the end-of-episode decision.
It knows nothing of TorchRL: :class:`racer.envs.TorcsEnv` batches lanes and
builds TensorDicts. A step is split into :meth:`TorcsLane.send` and
:meth:`TorcsLane.receive` so that a batched env can send to every lane before
it waits for any, letting the TORCS processes simulate side by side.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Optional

import numpy as np

from racer.envs.reward import (
    CONTACT_DISTANCE, RACE_TERMS, REWARDS, TERMS, RewardWeights, race_terms, reward_terms, weight_vector,
)  # fmt: skip
from racer.envs.termination import EndReason, TerminationConfig, TerminationTracker
from racer import protocol
from racer.envs.torcs.attached import AttachedServer
from racer.envs.torcs.camera import CameraConfig
from racer.envs.torcs.client import RaceOver, ScrClient, ServerLost
from racer.envs.torcs.instance import SYNC, TorcsCrashed, TorcsInstance
from racer.envs.torcs.race_file import RaceConfig

_F = protocol.SENSOR_SLICES
_NO_TERMS = (0.0,) * len(TERMS)
_NO_RACE_TERMS = (0.0,) * len(RACE_TERMS)
_NO_COMMAND = (0.0, 0.0, 0.0, 0.0, 0.0)
_REWARD_FIELDS = {name: _F[name] for name in ("angle", "damage", "distRaced", "speedX", "track", "trackPos")}
_RACE_REWARD_FIELDS = {**_REWARD_FIELDS, **{name: _F[name] for name in ("opponents", "racePos")}}
_DAMAGE, _OPPONENTS = _F["damage"].start, _F["opponents"]


def draw_grid(race: RaceConfig, rng: np.random.Generator) -> tuple[int, ...]:
    """Random distinct grid slots (1-based) for racer's cars among the race's cars, in racer's car order: any car
    may start ahead of the others (head to head, each policy gets the pole as often)."""
    return tuple(int(g) + 1 for g in rng.choice(race.cars, size=race.racers, replace=False))


def _reward_view(flat: np.ndarray, fields: dict[str, slice]) -> dict[str, list[float]]:
    """The ``fields`` the reward reads, as lists of Python floats (cheaper than numpy scalars here)."""
    values = flat.tolist()
    return {name: values[s] for name, s in fields.items()}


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
        reward: ``"time_trial"`` (Eq. 3-4) or ``"race"`` (Eq. 3-4 plus stage 2's proximity, overtake and
            contact terms, :mod:`racer.envs.reward`).
        reward_weights: a multiplier per reward term (:class:`racer.envs.reward.RewardWeights`, all 1.0: the
            seed's weights); the reward is the sum of the weighted terms.
        random_grid: draw racer's grid slots at random at every reset (seeded by ``env.set_seed``); TORCS
            starts again with the new grid when it differs from the last one. False: ``race.grid``.
        attach: ``HOST:PORT`` of an SCR server racer did not start (:mod:`racer.envs.torcs.attached`): the env
            drives the race it runs, one car; ``port``, ``timeout_us`` and ``bind`` are then the server's business.
            None: racer starts its own TORCS.
        track_length: m, the track's length where the server does not report it (``attach``); None: its report.
        camera: render every tick and observe it (``("camera", "rgb")``, :mod:`racer.envs.torcs.camera`): each
            instance runs TORCS's windowed race under its own Xvfb. None: the console race, no frames.
        lead_in: (low, high) m: before each episode of a lane's own race, a proportional controller
            (:class:`racer.envs.simple_driver.SimpleDriver` holding ``lead_in_speed``) drives the car from
            the grid until it has raced a distance drawn uniformly in [low, high] (seeded as ``random_grid``),
            and the episode starts there: a learner then starts along the lap, not only at the grid. The
            lead-in's ticks are no steps of the episode. None: every episode starts at the grid.
        lead_in_speed: km/h the lead-in's controller holds.
        action_repeat: ticks each step's command is held (the frame skip of pixel RL: TorchRL's
            ``FrameSkipTransform``, which this replaces because it steps on past an episode's end). A step then
            reports its last tick's sensors and frame, the sum of its ticks' rewards, reward terms and stale ticks,
            and a lap or contact of any of its ticks; it ends at the first tick whose episode ended. The end
            predicates (``termination``) still count ticks. 1: a step is a tick.
        retire: with ``race.racers > 1``, a car whose own episode ended (off the track, reversed, damage,
            stuck) is retired: parked (:data:`PARKED`) where it stopped, its rows done with its own end reason
            and no reward, while the other cars race on; the episode ends once every car's has (or the race
            does). For loops that step until each car is done (:func:`racer.evaluation.run_races`, the league).
            False: one car's end ends every car's (``RACE_OVER``), as a TorchRL collector, which resets a done
            row at once, needs.
    """

    race: RaceConfig = field(default_factory=RaceConfig)
    port: int = 3001
    timeout_us: int = SYNC
    bind: str = "127.0.0.1"
    termination: TerminationConfig = field(default_factory=TerminationConfig)
    on_crash: str = "raise"
    server_timeout: float = 2.0
    angles: tuple[float, ...] = protocol.DEFAULT_ANGLES
    reward: str = "time_trial"
    reward_weights: RewardWeights = field(default_factory=RewardWeights)
    random_grid: bool = False
    attach: Optional[str] = None
    track_length: Optional[float] = None
    camera: Optional[CameraConfig] = None
    retire: bool = False
    lead_in: Optional[tuple[float, float]] = None
    lead_in_speed: float = 60.0
    action_repeat: int = 1

    def validate(self) -> None:
        """Raise ValueError naming a bad value (the race's own checks need TORCS's paths: TorcsInstance)."""
        if self.lead_in is not None:
            if len(self.lead_in) != 2 or not 0.0 <= self.lead_in[0] <= self.lead_in[1]:
                raise ValueError(f"env.lead_in={list(self.lead_in)}: give [low, high], the metres raced before "
                                 "the hand-over, 0 <= low <= high (or leave it unset: every episode from the "
                                 "grid)")  # fmt: skip
            if not self.lead_in_speed > 0:
                raise ValueError(f"env.lead_in_speed={self.lead_in_speed}: give the lead-in's speed in km/h, > 0")
            if self.attach is not None or self.race.racers > 1:
                raise ValueError("env.lead_in drives each episode's start on a lane's own race: leave env.attach "
                                 "and race.racers unset with it")  # fmt: skip
        if not (isinstance(self.action_repeat, int) and self.action_repeat >= 1):
            raise ValueError(f"env.action_repeat={self.action_repeat}: give the ticks each command is held, an "
                             "integer >= 1 (1: a step is a tick)")  # fmt: skip
        if self.action_repeat > 1 and self.race.racers > 1:
            raise ValueError(f"env.action_repeat={self.action_repeat} with race.racers={self.race.racers}: racer's "
                             "cars of one race step tick by tick together; leave env.action_repeat at 1")  # fmt: skip
        if self.attach is not None:
            AttachedServer.parse(self.attach)
            if self.random_grid or self.race.racers > 1 or self.race.opponents:
                raise ValueError(
                    f"env.attach={self.attach}: racer drives one car on a server it did not start, in the race that "
                    "server runs; leave random_grid, race.racers and race.opponents at their defaults"
                )
        if self.camera is not None:
            if self.attach is not None or self.race.racers > 1:
                raise ValueError(
                    "env.camera renders the race of a TORCS racer starts, one of racer's cars in it: leave env.attach "
                    "and race.racers unset with a camera"
                )
            self.camera.validate()
        if self.track_length is not None and not self.track_length > 0:
            raise ValueError(f"env.track_length={self.track_length}: give the track's length in m (or leave it unset)")
        if self.on_crash not in ("raise", "restart"):
            raise ValueError(f"on_crash={self.on_crash!r}: use 'raise' or 'restart'")
        if self.reward not in REWARDS:
            raise ValueError(f"reward={self.reward!r}: use one of {REWARDS}")
        weight_vector(self.reward_weights)


@dataclass
class Tick:
    """What one lane reports for one step.

    Attributes:
        obs: raw sensor vector, float64, shape ``(protocol.SENSOR_SIZE,)``.
        reason: why the episode ends here (``EndReason.NONE`` while it runs).
        reward: Eq. 3-4 reward of the step (0 when the race or server ended it); a step of several ticks
            (``action_repeat``) is their sum (:meth:`after`).
        terms: the reward's terms in :data:`racer.envs.reward.TERMS` order, weighted by the config's
            ``reward_weights`` (their sum is ``reward``).
        lap_time: s of the lap completed at this step, 0 otherwise.
        stale: ticks the server simulated on a stale command during the step.
        sent: the command this step sent, after clamping: (accel, brake, steer,
            clutch, gear); zeros at the start of an episode.
        contact: 1 when a contact with another car began at this step (damage rose while an opponent was
            within :data:`racer.envs.reward.CONTACT_DISTANCE`), else 0.
    """

    obs: np.ndarray
    reason: EndReason = EndReason.NONE
    reward: float = 0.0
    terms: tuple[float, ...] = _NO_TERMS
    lap_time: float = 0.0
    stale: int = 0
    sent: tuple[float, ...] = _NO_COMMAND
    contact: int = 0

    def after(self, earlier: Tick | None) -> Tick:
        """This tick as the end of a step whose ``earlier`` ticks (their sum so far; None: none) came before it:
        its sensors, end and command, the sums of the rewards, terms and stale ticks, and a lap or a contact of
        any of them."""
        if earlier is None:
            return self
        terms = tuple(a + b for a, b in zip(earlier.terms, self.terms))
        return replace(self, reward=earlier.reward + self.reward, terms=terms, lap_time=self.lap_time or earlier.lap_time,
                       stale=earlier.stale + self.stale, contact=max(earlier.contact, self.contact))  # fmt: skip


class TorcsLane:
    """One TORCS instance on ``port`` with the state of its current episode.

    ``track_length`` (m) is the loaded track's centre-line length, known once
    TORCS has started (after the first :meth:`start_episode`). The lane holds
    the one copy of the previous tick's steering command (the reward's
    steer-rate term reads it). ``rewards=False`` skips the reward (each tick's
    ``reward`` and ``terms`` are 0) for drivers that score laps only.

    ``instance``: a TORCS process this lane shares with other lanes (racer's
    other cars in the same race, :class:`racer.envs.TorcsEnv` with
    ``race.racers > 1``); the env starts and restarts it, and such a lane
    starts its episodes with :meth:`next_race` (or :meth:`identify`) and
    :meth:`begin`. None: the lane's own instance, started by
    :meth:`start_episode`.
    """

    def __init__(self, config: TorcsEnvConfig, port: int, rewards: bool = True,
                 instance: TorcsInstance | None = None) -> None:  # fmt: skip
        config.validate()
        self.config = config
        self.port = port
        self.rewards = rewards
        self._weights = weight_vector(config.reward_weights)
        if instance is None and config.attach:
            instance = AttachedServer.parse(config.attach, config.race)
            self.port = instance.port
        self.instance = instance or TorcsInstance(
            race=config.race, port=port, timeout_us=config.timeout_us, bind=config.bind, camera=config.camera
        )
        self.rng = np.random.default_rng()  # the random grid's draws (TorcsEnv.set_seed seeds it)
        self.client: ScrClient | None = None
        self.tracker = TerminationTracker(config.termination)
        self.obs = np.zeros(protocol.SENSOR_SIZE)
        #: The frame of the tick in :attr:`obs` (RGB, depth or None), with a camera; None without.
        self.frame: tuple[np.ndarray, np.ndarray | None] | None = None
        self._tick = 0  # the race's ticks received (1 = its first message): the robot's frame numbers
        self.track_length: float | None = None
        self._in_race = False
        self._sent = _NO_COMMAND
        self._prev_steer = 0.0
        self._stale_before = 0
        self._race_over = False
        self._contact = False

    # -- episodes ------------------------------------------------------------

    def start_episode(self) -> np.ndarray:
        """A fresh standing start on this lane's own instance; returns its first sensor vector (owned by the
        lane)."""
        if self.config.random_grid and self.new_grid() and self.instance.running:
            try:
                self.next_race()  # the race ends in TORCS (its standings logged) before the new grid's process
            except ServerLost:
                pass
            self.instance.stop()
        return self.begin(self._new_race())

    def new_grid(self) -> bool:
        """Draw the instance's race a random grid; True when it differs from the one TORCS runs."""
        grid = draw_grid(self.instance.race, self.rng)
        if grid == self.instance.race.slots:
            return False
        self.instance.race = replace(self.instance.race, grid=grid)
        return True

    def begin(self, flat: np.ndarray) -> np.ndarray:
        """Start the race, and its episode, whose first sensor vector is ``flat``; returns the lane's copy of it."""
        self._in_race = True
        self.obs = flat.copy()
        self._tick = 1
        self._read_frame()
        if self.track_length is None:
            self.track_length = self.config.track_length or self.instance.track_length()
        return self.hand_over()

    def hand_over(self) -> np.ndarray:
        """Start an episode at the race's current tick (the end counters, the last command and contact
        cleared); returns :attr:`obs`."""
        self.tracker.reset()
        self._sent = _NO_COMMAND
        self._prev_steer = 0.0
        self._contact = False
        return self.obs

    def _read_frame(self) -> None:
        """The frame of tick :attr:`_tick`, into :attr:`frame` (a rendering instance's; nothing otherwise)."""
        if self.instance.frames is not None:
            self.frame = self.instance.frames.read(self._tick)

    def open_client(self) -> ScrClient:
        """This lane's SCR client (made at the first call)."""
        if self.client is None:
            host = "127.0.0.1" if self.config.bind in ("0.0.0.0", "") else self.config.bind
            if isinstance(self.instance, AttachedServer):
                host = self.instance.host
            self.client = ScrClient(self.port, host, angles=self.config.angles, server_timeout=self.config.server_timeout)
        return self.client

    def identify(self) -> np.ndarray:
        """Identify to a freshly started TORCS; raises :class:`TorcsCrashed` (with the log) when it does not
        answer."""
        try:  # a TORCS that exits while we wait (a port another program took, a bad race) is reported at once
            return self.client.identify(deadline=self.instance.race_load_s, alive=self._alive, first=self._first_wait)
        except ServerLost as e:
            self.instance.check_health()  # a precise error when TORCS died (busy port, bad race)
            raise TorcsCrashed(f"{e}; TORCS log {self.instance.log_path}:\n{self.instance.log_tail()}") from None

    def _alive(self) -> None:
        """Raise :class:`PortBusy` or :class:`TorcsCrashed` (with the log) when the TORCS process has exited;
        else nudge the instance on towards its race."""
        if not self.instance.running:
            self.instance.check_health()
        self.instance.nudge()

    def _connect(self) -> np.ndarray:
        """Start (or restart) TORCS and identify; returns the first sensor vector."""
        self.instance.client = self.open_client().local_address  # the robot obeys this socket alone
        if self.instance.running:
            self.instance.restart_process()
        else:
            self.instance.start()
        return self.identify()

    def next_race(self) -> np.ndarray:
        """The next race of the running TORCS: ask for a restart when a race runs, else identify to the
        race that waits. Raises :class:`ServerLost` when TORCS does not answer (it ran out of races, or
        died)."""
        nudge, first = self.instance.nudge, self._first_wait
        if self._in_race:
            return self.client.restart(self.instance.race_load_s, alive=nudge, first=first)
        waiting = self.instance.race_load_s if self.instance.renders else 2.0
        return self.client.identify(deadline=waiting, alive=nudge, first=first)

    @property
    def _first_wait(self) -> float | None:
        """s from identification to the race's first message: a rendering instance loads its car models
        between them (None: the client's ``server_timeout``)."""
        return self.instance.race_load_s if self.instance.renders else None

    def _new_race(self) -> np.ndarray:
        if self.client is None or not self.instance.running:
            return self._connect()
        try:
            return self.next_race()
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
        self._tick += 1 + self.client.stale_ticks - self._stale_before
        self._read_frame()
        lap_time = None
        if cur[_F["curLapTime"]][0] < prev[_F["curLapTime"]][0] and cur[_F["lastLapTime"]][0] > 0:
            lap_time = float(cur[_F["lastLapTime"]][0])
        steer = self._sent[2]
        contact = cur[_DAMAGE] > prev[_DAMAGE] and cur[_OPPONENTS].min() < CONTACT_DISTANCE
        onset, self._contact = contact and not self._contact, contact
        terms = _NO_TERMS
        if self.rewards:
            race_reward = self.config.reward == "race"
            fields = _RACE_REWARD_FIELDS if race_reward else _REWARD_FIELDS
            now, before = _reward_view(cur, fields), _reward_view(prev, fields)
            race = race_terms(now, before, onset).values() if race_reward else _NO_RACE_TERMS
            terms = (*reward_terms(now, before, steer, self._prev_steer, lap_time).values(), *race)
            if self._weights is not None:
                terms = tuple(w * t for w, t in zip(self._weights, terms))
        reason = self.tracker.update(
            cur[_F["trackPos"]][0], cur[_F["angle"]][0], cur[_F["damage"]][0], cur[_F["distRaced"]][0]
        )
        self.obs = cur
        self._prev_steer = steer
        stale = self.client.stale_ticks - self._stale_before
        return Tick(cur, reason, sum(terms), terms, lap_time or 0.0, stale, self._sent, int(onset))

    def close(self) -> None:
        """Release the socket and stop TORCS (by its own process group; a shared instance is stopped once, by
        whichever lane closes first)."""
        if self.client is not None:
            self.client.close()
            self.client = None
        self.instance.close()
