"""``TorcsEnv``: a TorchRL environment over real headless TORCS.

``TorcsEnv()`` drives one instance (batch size ``[]``); ``TorcsEnv(num_envs=N)``
drives N instances on ports ``port .. port + N - 1`` as one batched env (batch
size ``[N]``, partial resets through ``"_reset"``): every step sends all N
commands before it waits for any reply, so the TORCS processes simulate side
by side while TorchRL's per-step work is paid once for all N.

A race with ``race.racers = N > 1`` puts N of racer's cars in one TORCS
process (ports ``port .. port + N - 1``): the env's batch is those cars
(batch size ``[N]``), so one batched policy races itself, or each row is
another checkpoint's. racer's robot sends every car its sensors for a tick
before it waits for any reply, so a step is the same send-all, receive-all.
The cars share one race, so they share one episode: when any car's episode
ends, every other car's ends with it (``RACE_OVER``, truncated), and a reset
restarts them all (a partial reset is an error). With ``retire=True`` a car
whose own episode ended is parked instead while the others race on
(:class:`TorcsEnvConfig`).

Keys (every leaf but the camera's has shape ``batch + (n,)``):

Observation
    ``("scr", NAME)``      raw SCR sensor fields, float32, one per entry of
                           ``protocol.SENSORS`` (its count, unit, bounds and
                           meaning), in the standard server's units; Bounded
                           where the table gives finite bounds.
    ``"end_reason"``       int64 (1): :class:`EndReason` code, 0 while running.
    ``"stale_ticks"``      int64 (1): ticks the server simulated on a stale
                           command during this step (always 0 when synchronous).
    A step is one tick, or ``action_repeat`` ticks of one command
    (:class:`TorcsEnvConfig`): then its sensors and frame are its last tick's,
    its reward and stale ticks the sums of its ticks'.
    ``"lap_time"``         float32 (1): seconds of the lap completed at this
                           step, 0 otherwise.
    ``("camera", "rgb")``  with ``camera=CameraConfig(...)`` only: uint8
                           ``batch + (H, W, 3)``, the rendered frame of the
                           tick the SCR fields report, top row first;
                           ``("camera", "depth")`` float32 ``batch + (H, W, 1)``
                           window depth in [0, 1] with ``depth=True``
                           (:mod:`racer.envs.torcs.camera`; TorchRL's
                           ``ToTensorImage`` and ``CatFrames`` take these
                           keys, ``Resize`` and ``GrayScale`` too where
                           torchvision is installed).
Per-episode totals (laps, best lap, stale ticks, return) come from the
:class:`racer.transforms.EpisodeStats` transform.
Action (the SCR command)
    ``("command", "accel")``, ``"brake"``, ``"clutch"``: float32 in [0, 1];
    ``("command", "steer")``: float32 in [-1, 1], +1 full left;
    ``("command", "gear")``: int64 in [-1, 7]. Optionally
    ``("command", "focus")``: degrees in [-90, 90] to ask for focus beams.
Race
    ``"contact"``          int64 (1): 1 when a contact with another car began
                           at this step (damage rose with an opponent within
                           6 m), else 0. The race position is ``("scr", "racePos")``.
Reward ``"reward"`` (1): seed 004's Eq. 3-4 (:mod:`racer.envs.reward`), or
with ``reward="race"`` stage 2's proximity, overtake and contact terms on top.
Done ``"done"``, ``"terminated"``, ``"truncated"`` (1): failures terminate,
time limits and the end of the race truncate (:mod:`racer.envs.termination`).

:class:`racer.transforms.DrivingAids` maps a policy's 2-dim action to the
command.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from racer.envs.termination import EndReason
from racer import protocol
from racer.envs.torcs.client import ScrClient, ServerLost
from racer.envs.torcs.instance import TorcsCrashed, TorcsInstance
from racer.envs.torcs_lane import Tick, TorcsEnvConfig, TorcsLane
from racer.envs.reward import TERMS
from racer.envs.simple_driver import SimpleDriver
from racer.keys import (
    CAMERA, CONTACT, COMMAND, DEPTH, END_REASON, LAP_TIME, REWARD_TERMS, RGB, SCR, SENT, STALE_TICKS, TRACK_LENGTH,
)  # fmt: skip

__all__ = ["COMMAND_FIELDS", "TorcsEnv", "TorcsEnvConfig", "commands_from", "scr_fields"]

COMMAND_FIELDS = ("accel", "brake", "steer", "clutch", "gear")
#: The command a retired car gets (``TorcsEnvConfig.retire``): full brake in neutral, wheels straight.
PARKED = protocol.Command(accel=0.0, brake=1.0, steer=0.0, clutch=0.0, gear=0)
#: The command's gear range, the sensor's: -1 reverse, 0 neutral, 1 .. 7 forward (car1-ow1 has 7 ratios).
GEARS = (int(protocol.SENSORS["gear"].low), int(protocol.SENSORS["gear"].high))
#: |trackPos| at which a lead-in (``TorcsEnvConfig.lead_in``) hands the car over early, before it leaves the track.
LEAD_IN_EDGE = 0.9
_F = protocol.SENSOR_SLICES
_SIZES = list(protocol.SENSOR_FIELDS.values())
_NAMES = list(protocol.SENSOR_FIELDS)
# the float outputs of a step in one tensor: lap_time, reward, track_length, sent (5), reward_terms
_TERMS_AT = 3 + len(COMMAND_FIELDS)
_FLOATS = _TERMS_AT + len(TERMS)


def scr_fields(flats: np.ndarray, batch: torch.Size | tuple = ()) -> TensorDict:
    """The ``("scr", NAME)`` TensorDict (float32, ``batch + (n,)`` per field) of raw sensor vectors
    (``flats``: ``batch + (protocol.SENSOR_SIZE,)``)."""
    fields = torch.from_numpy(flats.astype(np.float32)).split(_SIZES, dim=-1)
    return TensorDict._new_unsafe(dict(zip(_NAMES, fields)), batch_size=batch)


def commands_from(command, n: int, shape: tuple[int, ...] | None = None) -> list[protocol.Command]:
    """``n`` SCR commands from a mapping of :data:`COMMAND_FIELDS` (and optionally ``focus``) to tensors
    holding ``n`` values each (of ``shape`` when given).

    accel, brake, clutch and steer are clamped to their ranges ([0, 1], [-1, 1]); a missing field, a
    wrong shape, a non-finite value or a gear that is not an integer in [-1, 7] is an error, raised
    before anything is sent."""
    columns = {}
    for name in COMMAND_FIELDS:
        v = command.get(name, None)
        if v is None:
            raise KeyError(f"the action lacks ('command', {name!r}); TorcsEnv needs all of {COMMAND_FIELDS}")
        if (shape is not None and tuple(v.shape) != shape) or math.prod(v.shape) != n:
            want = shape if shape is not None else f"{n} value(s)"
            raise ValueError(f"action ('command', {name!r}) has shape {tuple(v.shape)}; the env's spec is {want}")
        values = v.reshape(-1).tolist()
        bad = [x for x in values if not math.isfinite(x)]
        if bad:
            raise ValueError(
                f"action ('command', {name!r}) is {bad[0]}; the policy produced a non-finite value "
                "(check the policy's weights and inputs for NaN)"
            )
        columns[name] = values
    bad_gears = [g for g in columns["gear"] if g != int(g) or not GEARS[0] <= g <= GEARS[1]]
    if bad_gears:
        raise ValueError(
            f"action ('command', 'gear') is {bad_gears[0]}; a gear is an integer in [{GEARS[0]}, {GEARS[1]}] "
            "(-1 reverse, 0 neutral)"
        )
    focus = command.get("focus", None)
    focus = focus.reshape(-1).tolist() if focus is not None else [360.0] * n
    return [
        protocol.Command(
            accel=min(max(accel, 0.0), 1.0),
            brake=min(max(brake, 0.0), 1.0),
            steer=min(max(steer, -1.0), 1.0),
            clutch=min(max(clutch, 0.0), 1.0),
            gear=int(round(gear)),
            focus=f,
        )
        for accel, brake, steer, clutch, gear, f in zip(*(columns[k] for k in COMMAND_FIELDS), focus)
    ]


class TorcsEnv(EnvBase):
    """TorchRL environment over real headless TORCS; see the module docstring for keys.

    Args:
        config: a :class:`TorcsEnvConfig`; keyword arguments override its fields
            (``TorcsEnv(port=3002, timeout_us=10000)``).
        num_envs: None for one instance (batch size ``[]``), or N instances
            batched in this process (batch size ``[N]``, ports ``port + i``).
            A race of several racer cars (``race.racers > 1``) is one instance
            whose batch is its cars; it takes no ``num_envs``.

    TORCS starts lazily at the first ``reset()``; ``close()`` stops it.
    ``reset()`` restarts the race at the grid (same first observation every
    time, unless ``random_grid`` draws another grid).
    """

    def __init__(self, config: TorcsEnvConfig | None = None, *, num_envs: int | None = None, **overrides) -> None:
        if num_envs is not None and num_envs < 1:
            raise ValueError(f"num_envs={num_envs}: use None for one unbatched instance or a count >= 1")
        cfg = config or TorcsEnvConfig()
        for k, v in overrides.items():
            if not hasattr(cfg, k):
                raise TypeError(f"TorcsEnv got an unknown option {k!r}; options: {list(TorcsEnvConfig.__annotations__)}")
            setattr(cfg, k, v)
        cfg.validate()
        racers = cfg.race.racers
        if cfg.attach and num_envs not in (None, 1):
            raise ValueError(f"num_envs={num_envs} with env.attach={cfg.attach}: racer drives one car of a server it "
                             "did not start; leave num_envs unset")  # fmt: skip
        if racers > 1 and num_envs is not None:
            raise ValueError(
                f"num_envs={num_envs} with race.racers={racers}: a race of several racer cars is one TORCS "
                "process whose batch is its cars; leave num_envs unset"
            )
        batch = torch.Size([racers] if racers > 1 else [] if num_envs is None else [num_envs])
        super().__init__(device="cpu", batch_size=batch)
        self.config = cfg
        if racers > 1:
            shared = TorcsInstance(race=cfg.race, port=cfg.port, timeout_us=cfg.timeout_us, bind=cfg.bind)
            self.lanes = [TorcsLane(cfg, cfg.port + i, instance=shared) for i in range(racers)]
        else:
            self.lanes = [TorcsLane(cfg, cfg.port + i) for i in range(num_envs or 1)]
        self._command_shape = tuple(batch) + (1,)
        self._retired: list[EndReason] = [EndReason.NONE] * len(self.lanes)  # each car's own end (retire)
        self._make_specs()

    @property
    def instance(self) -> TorcsInstance:
        """The first (or only) lane's TORCS instance."""
        return self.lanes[0].instance

    @property
    def track_length(self) -> float | None:
        """m, the loaded track's centre-line length as TORCS reports it (None before the first reset)."""
        return self.lanes[0].track_length

    @property
    def ignored_datagrams(self) -> int:
        """Datagrams the robots ignored because a stranger (not this env's client) sent them, all lanes."""
        return sum(instance.ignored_datagrams() for instance in {id(lane.instance): lane.instance for lane in self.lanes}.values())

    @property
    def client(self) -> ScrClient | None:
        """The first (or only) lane's SCR client (None before the first reset)."""
        return self.lanes[0].client

    # -- specs ---------------------------------------------------------------

    def _make_specs(self) -> None:
        b = tuple(self.batch_size)

        def leaf(spec_cls, n, dtype, *bounds):
            return spec_cls(*bounds, shape=b + (n,), dtype=dtype)

        scr = {}
        for name, f in protocol.SENSORS.items():
            bounds = (f.low, f.high) if f.bounded else ()
            scr[name] = leaf(Bounded if f.bounded else Unbounded, f.count, torch.float32, *bounds)
        self.observation_spec = Composite(
            {
                SCR: Composite(scr, shape=b),
                END_REASON: leaf(Unbounded, 1, torch.int64),
                STALE_TICKS: leaf(Unbounded, 1, torch.int64),
                CONTACT: leaf(Unbounded, 1, torch.int64),
                LAP_TIME: leaf(Unbounded, 1, torch.float32),
                TRACK_LENGTH: leaf(Unbounded, 1, torch.float32),
                SENT: leaf(Unbounded, len(COMMAND_FIELDS), torch.float32),
                REWARD_TERMS: leaf(Unbounded, len(TERMS), torch.float32),
            },
            shape=b,
        )
        camera = self.config.camera
        if camera is not None:
            frames = {RGB: Bounded(0, 255, shape=b + (*camera.shape, 3), dtype=torch.uint8)}
            if camera.depth:
                frames[DEPTH] = Bounded(0.0, 1.0, shape=b + (*camera.shape, 1), dtype=torch.float32)
            self.observation_spec[CAMERA] = Composite(frames, shape=b)
        command = Composite(
            accel=leaf(Bounded, 1, torch.float32, 0.0, 1.0),
            brake=leaf(Bounded, 1, torch.float32, 0.0, 1.0),
            steer=leaf(Bounded, 1, torch.float32, -1.0, 1.0),
            clutch=leaf(Bounded, 1, torch.float32, 0.0, 1.0),
            gear=leaf(Bounded, 1, torch.int64, *GEARS),
            shape=b,
        )
        self.action_spec = Composite({COMMAND: command}, shape=b)
        self.reward_spec = leaf(Unbounded, 1, torch.float32)
        self.done_spec = Composite(
            done=Categorical(2, shape=b + (1,), dtype=torch.bool),
            terminated=Categorical(2, shape=b + (1,), dtype=torch.bool),
            truncated=Categorical(2, shape=b + (1,), dtype=torch.bool),
            shape=b,
        )

    # -- EnvBase -------------------------------------------------------------

    @property
    def shared_race(self) -> bool:
        """True when the lanes are racer's cars in one race (``race.racers > 1``)."""
        return self.config.race.racers > 1

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = tensordict.get("_reset", None) if tensordict is not None else None
        which = [True] * len(self.lanes) if mask is None else mask.reshape(-1).tolist()
        if self.shared_race:
            if not all(which):
                raise ValueError(
                    f"_reset={which}: racer's cars of one race share its episode; reset all of them or none"
                )
            self._retired = [EndReason.NONE] * len(self.lanes)
            return self._output([Tick(obs) for obs in self._start_race()], with_reward=False)
        ticks = [Tick(self._lead_in(lane, lane.start_episode()) if reset else lane.obs)
                 for lane, reset in zip(self.lanes, which)]  # fmt: skip
        return self._output(ticks, with_reward=False)

    def _lead_in(self, lane: TorcsLane, flat: np.ndarray) -> np.ndarray:
        """With ``lead_in``: drive ``lane``'s fresh race with :class:`SimpleDriver` until the car has raced the
        episode's drawn distance (or a failure or the race's end stops it, or it nears the track's edge), then start
        the episode there; returns its first sensor vector. Without: ``flat`` as it is."""
        if self.config.lead_in is None:
            return flat
        distance = lane.rng.uniform(*self.config.lead_in)
        speed = self.config.lead_in_speed
        driver = SimpleDriver(min_speed=speed, max_speed=speed)
        raced, pos = _F["distRaced"].start, _F["trackPos"].start
        while flat[raced] < distance and abs(flat[pos]) < LEAD_IN_EDGE:
            command = driver(TensorDict({SCR: scr_fields(flat)})).get(COMMAND)
            lane.send(commands_from(command, 1)[0])
            tick = lane.receive()
            # the episode's time limit counts from the hand-over
            if tick.reason not in (EndReason.NONE, EndReason.TIME_LIMIT):
                break
            flat = tick.obs
        return lane.hand_over()

    def _start_race(self) -> list[np.ndarray]:
        """A fresh standing start of every car of the shared race: each car's client asks for the next race at
        once (the robot waits for all of them), TORCS (re)started when it does not answer."""
        lanes, instance = self.lanes, self.lanes[0].instance
        instance.client = [lane.open_client().local_address for lane in lanes]
        fresh = self.config.random_grid and lanes[0].new_grid()
        with ThreadPoolExecutor(len(lanes)) as pool:
            if instance.running:
                try:
                    # the race ends in TORCS (its standings logged) even when a new grid needs a new process
                    flats = list(pool.map(TorcsLane.next_race, lanes))
                    if not fresh:
                        return [lane.begin(flat) for lane, flat in zip(lanes, flats)]
                except ServerLost:
                    pass  # the race file ran out of races, or TORCS died between episodes
            instance.restart_process() if instance.running else instance.start()
            try:
                return [lane.begin(flat) for lane, flat in zip(lanes, pool.map(TorcsLane.identify, lanes))]
            except TorcsCrashed:
                instance.stop()  # the cars that did identify wait in vain: no half-started race is kept
                raise

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        commands = [cmd if out == EndReason.NONE else PARKED for cmd, out in zip(self._commands(tensordict), self._retired)]
        ticks: list[Tick | None] = [None] * len(self.lanes)
        running = range(len(self.lanes))
        for _ in range(self.config.action_repeat):  # each lane's command held until its step's end
            for i in running:
                self.lanes[i].send(commands[i])
            for i in running:
                ticks[i] = self.lanes[i].receive().after(ticks[i])
            running = [i for i in running if ticks[i].reason == EndReason.NONE]
        if self.shared_race:
            self._share_ends(ticks)
        return self._output(ticks, with_reward=True)

    def _share_ends(self, ticks: list[Tick]) -> None:
        """The shared race's ends, in place: a retired car keeps its own end reason and gets no reward; any
        other car's end (every car's without ``retire``, the race's own always) ends the rest (``RACE_OVER``)."""
        for i, t in enumerate(ticks):
            if self._retired[i] != EndReason.NONE:
                ticks[i] = replace(t, reason=self._retired[i], reward=0.0, terms=(0.0,) * len(t.terms))
            elif self.config.retire and t.reason not in (EndReason.NONE, EndReason.RACE_OVER, EndReason.SERVER_LOST):
                self._retired[i] = t.reason
        racing = [t for i, t in enumerate(ticks) if self._retired[i] == EndReason.NONE]
        if any(t.reason != EndReason.NONE for t in racing):
            for t in racing:  # the race is over for every car still in it
                if t.reason == EndReason.NONE:
                    t.reason = EndReason.RACE_OVER

    def _commands(self, td: TensorDictBase) -> list[protocol.Command]:
        command = td.get(COMMAND, None)
        if command is None:
            raise KeyError(
                f"the action lacks the 'command' entry; TorcsEnv takes the SCR command {COMMAND_FIELDS} under "
                "'command' (use the driving-aids transform to map a 2-dim policy action to it)"
            )
        return commands_from(command, len(self.lanes), self._command_shape)

    def _output(self, ticks: list[Tick], with_reward: bool) -> TensorDictBase:
        b = self.batch_size
        flats = ticks[0].obs if not b else np.stack([t.obs for t in ticks])
        ints = torch.tensor([[int(t.reason), t.stale, t.contact] for t in ticks]).reshape(*b, 3)
        floats = torch.tensor(
            [[t.lap_time, t.reward, lane.track_length, *t.sent, *t.terms] for t, lane in zip(ticks, self.lanes)],
            dtype=torch.float32,
        ).reshape(*b, _FLOATS)
        flags = torch.tensor(
            [[t.reason != EndReason.NONE, t.reason != EndReason.NONE and not t.reason.truncates, t.reason.truncates]
             for t in ticks]
        ).reshape(*b, 3)  # fmt: skip
        # slices rather than split(): views either way, slicing is the cheaper call
        out = {
            SCR: scr_fields(flats, b),
            END_REASON: ints[..., 0:1],
            STALE_TICKS: ints[..., 1:2],
            CONTACT: ints[..., 2:3],
            LAP_TIME: floats[..., 0:1],
            TRACK_LENGTH: floats[..., 2:3],
            SENT: floats[..., 3:_TERMS_AT],
            REWARD_TERMS: floats[..., _TERMS_AT:],
            "done": flags[..., 0:1],
            "terminated": flags[..., 1:2],
            "truncated": flags[..., 2:3],
        }
        if with_reward:
            out["reward"] = floats[..., 1:2]
        if self.config.camera is not None:
            out[CAMERA] = self._frames(b)
        return TensorDict._new_unsafe(out, batch_size=b)

    def _frames(self, b: torch.Size) -> TensorDict:
        """The lanes' current frames as the ``"camera"`` entry."""
        def pick(k: int) -> torch.Tensor:  # 0: RGB, 1: depth
            return torch.from_numpy(np.stack([lane.frame[k] for lane in self.lanes]) if b else self.lanes[0].frame[k])

        frames = {RGB: pick(0)}
        if self.config.camera.depth:
            frames[DEPTH] = pick(1)
        return TensorDict._new_unsafe(frames, batch_size=b)

    def _step_proc_data(self, next_tensordict_out: TensorDictBase) -> TensorDictBase:
        """Skip EnvBase's per-step completion of missing done keys and reward reshapes.

        :meth:`_output` always writes the reward and every done key in their
        spec shapes, so the generic pass (a walk over the done spec on every
        step, a large share of the step's cost) has nothing to do. With
        ``run_type_checks`` on, EnvBase's checking version runs instead.
        """
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict_out)
        return next_tensordict_out

    def _set_seed(self, seed: int | None) -> None:
        """TORCS physics is deterministic: only the draws of ``random_grid`` and ``lead_in`` are seeded (lane i by
        ``seed + i``)."""
        for i, lane in enumerate(self.lanes):
            lane.rng = np.random.default_rng(None if seed is None else seed + i)

    def grid_rng_state(self) -> list[dict]:
        """Each lane's ``random_grid`` and ``lead_in`` generator state (numpy's bit-generator dicts), for a
        checkpoint: a run resumed with :meth:`set_grid_rng_state` draws the grids and lead-ins the uninterrupted run
        would have."""
        return [lane.rng.bit_generator.state for lane in self.lanes]

    def set_grid_rng_state(self, states: list[dict]) -> None:
        """Restore what :meth:`grid_rng_state` returned (one state per lane)."""
        if len(states) != len(self.lanes):
            raise ValueError(f"{len(states)} random-grid states for {len(self.lanes)} lanes: resume with the run's "
                             "own collector.envs")  # fmt: skip
        for lane, state in zip(self.lanes, states):
            lane.rng.bit_generator.state = state

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Stop every TORCS instance (by its own process group) and release the sockets."""
        for lane in self.lanes:
            lane.close()
        super().close(raise_if_closed=raise_if_closed)
